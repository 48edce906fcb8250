"""SpikePingpong: robot table tennis after the SpikePingpong paper (ICLR 2026).

Importing the package imports neither torch nor any hardware SDK (STYLE 11).
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
