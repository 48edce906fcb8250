"""The code version every result records: the package version, with the git commit in a checkout (a bottom
layer, beside `atomic`: training and evaluation both stamp their outputs with it)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from spikepingpong import __version__


def code_version() -> str:
    """The package version, with the git commit when run from a checkout."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{__version__}+{commit}" if commit else __version__
