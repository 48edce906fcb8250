"""numba, set up once: its on-disk cache goes to a writable place, never into the installed package.
Import numba's names from here (njit, prange), never numba itself first: numba reads its cache
folder once, when it is first imported.

numba caches compiled kernels beside their source by default, which fails on a read-only install.
Unless NUMBA_CACHE_DIR is set already, the cache goes to $XDG_CACHE_HOME/spikepingpong/numba (or
~/.cache/...); if that is not writable either, to a per-user folder under the system's temporary
folder; if nothing is writable, kernels are compiled in memory on every run (`CACHING` False). A cold
cache only costs compile time, which the benchmarks report apart from their measurements.

Within that folder, each version of the package's sources has a subfolder of its own, named by a
digest of every source file (`source_key`). numba invalidates a cached kernel only when its own file
changes, not when a kernel it calls from another file does (the one RK4 step in `physics/flight.py` is
compiled into kernels in `kernel.py`, `landing.py` and the planner): without this, an edit of the
shared step would leave every caller's cached build running the old one, silently.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(name)
    return True


def source_key(root: Path | None = None) -> str:
    """A digest (16 hex digits) of the names and bytes of every .py file under `root` (default: this
    package): the cache subfolder of this version of the sources."""
    root = Path(__file__).parent if root is None else Path(root)
    digest = hashlib.blake2b(digest_size=8)
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        try:
            digest.update(path.read_bytes())
        except OSError:  # unreadable: its name and size stand in for it
            digest.update(str(path.stat().st_size).encode())
        digest.update(b"\0")
    return digest.hexdigest()


def _cache_dir() -> Path | None:
    key = source_key()
    if os.environ.get("NUMBA_CACHE_DIR"):
        chosen = Path(os.environ["NUMBA_CACHE_DIR"])
        if chosen.name not in (key, f"spikepingpong-{key}"):  # (not already chosen here, by a parent process)
            chosen = chosen / f"spikepingpong-{key}"
        return chosen if _writable(chosen) else None
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    for folder in (base / "spikepingpong" / "numba",
                   Path(tempfile.gettempdir()) / f"spikepingpong-numba-{os.getuid() if hasattr(os, 'getuid') else 0}"):
        if _writable(folder / key):
            return folder / key
    return None


_DIR = _cache_dir()
CACHING = _DIR is not None
if CACHING:
    os.environ["NUMBA_CACHE_DIR"] = str(_DIR)

import numba  # noqa: E402  (after the cache folder is chosen: numba reads it once, at its import)
from numba import prange  # noqa: E402

__all__ = ["CACHING", "njit", "prange"]


def njit(*args, **kwargs):
    """numba.njit with the on-disk cache where it can be written (and none where it cannot)."""
    kwargs.setdefault("cache", CACHING)
    if not CACHING:  # nowhere writable: compile in memory, even where a kernel asks for the cache
        kwargs["cache"] = False
    return numba.njit(*args, **kwargs)
