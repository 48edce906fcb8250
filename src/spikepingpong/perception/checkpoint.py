"""Checkpoints of the learned models as NumPy .npz files: the weights, the normalisers and a JSON
metadata entry (format, config, model card), read and written the same way for every model (no torch
needed to load one)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from spikepingpong.atomic import atomic_write_bytes

META = "__meta__"


def read_npz(path: Path, what: str) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, metadata) of a checkpoint; a ValueError naming the file and `what` it should have been."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"{path}: no such {what} checkpoint") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a {what} checkpoint ({exc})") from None
    if META not in data:
        raise ValueError(f"{path}: not a {what} checkpoint (no metadata)")
    try:
        meta = json.loads(str(data.pop(META)))
    except json.JSONDecodeError:
        raise ValueError(f"{path}: not a {what} checkpoint (unreadable metadata)") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: not a {what} checkpoint (its metadata is not an object)")
    return data, meta


def open_model(path: Path, what: str, fmt: str, version: int, config_type):
    """(arrays, metadata, config) of a model checkpoint of format `fmt` v`version`, its config rebuilt as
    `config_type`; a ValueError naming the file for anything else."""
    data, meta = read_npz(path, what)
    if meta.get("format") != fmt or meta.get("format_version") != version:
        raise ValueError(f"{path}: expected a {fmt} v{version} checkpoint, got {meta.get('format')} "
                         f"v{meta.get('format_version')}")
    try:
        config = config_type(**meta["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: a {what} config this version cannot read ({exc})") from None
    return data, meta, config


def write_npz(path: Path | str, meta: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write a checkpoint atomically."""
    buf = io.BytesIO()
    np.savez(buf, **{META: np.array(json.dumps(meta)), **arrays})  # type: ignore[arg-type]
    atomic_write_bytes(path, buf.getvalue())
