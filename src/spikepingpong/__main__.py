import sys

from spikepingpong.cli import main

sys.exit(main())
