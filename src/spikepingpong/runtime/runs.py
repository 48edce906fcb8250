"""Run folders and atomic writes: every result lands in a timestamped folder with its config, seed
and code version; a file is written to a temporary name and renamed, so a crash leaves no half file."""

from __future__ import annotations

import subprocess
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from spikepingpong import __version__
from spikepingpong.atomic import atomic_write_bytes, atomic_write_json

__all__ = ["atomic_save_figure", "atomic_write_bytes", "atomic_write_json", "code_version", "make_run_dir"]


def code_version() -> str:
    """The package version, with the git commit when run from a checkout."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{__version__}+{commit}" if commit else __version__


def make_run_dir(root: Path | str, kind: str) -> Path:
    """A new folder root/<UTC time>-<kind>, made unique with a counter if needed."""
    root = Path(root)
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    for k in range(1000):
        path = root / (f"{stamp}-{kind}" if k == 0 else f"{stamp}-{kind}-{k}")
        try:
            path.mkdir(parents=True, exist_ok=False)
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"could not make a run folder under {root}")


def atomic_save_figure(fig: Any, path: Path | str) -> None:
    """Save a matplotlib figure atomically (format from the suffix)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
