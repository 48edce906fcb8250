"""Run folders and atomic writes: every result lands in a timestamped folder with its config, seed
and code version; a file is written to a temporary name and renamed, so a crash leaves no half file."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

from spikepingpong.atomic import atomic_save_figure, atomic_write_bytes, atomic_write_json
from spikepingpong.version import code_version

__all__ = ["atomic_save_figure", "atomic_write_bytes", "atomic_write_json", "code_version", "make_run_dir"]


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
