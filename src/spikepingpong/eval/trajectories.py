"""Reading recorded ball trajectories, and the documented transform from each file's frame to ours.

Layouts:
- HDF5 like MPI's ball_prediction data: group ``originals/<n>/`` per throw with ``time_stamps`` (s)
  and ``positions`` (N x 3, m). Its frame ("mpi"): x along the table length (the ball travels from
  x ~ 0 to x ~ 2.7), y across, z up from the floor. To ours: x_w = y, y_w = 1.37 - x, z_w = z - z_table.
  z_table = 0.739 m: the ball centre at the bounce, from parabola fits on both sides of every bounce
  in the shared files, is at 0.759 m (std 1-5 mm), one radius above the surface.
- CSV with a header naming at least ``t,x,y,z`` (s, m), one throw per file, or several told apart by
  an optional ``throw`` column. Its frame is ours ("world") unless told otherwise.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spikepingpong import constants as C

MPI_TABLE_Z = 0.739  # m, the table surface in the MPI files' frame (see above)
FRAMES = ("world", "mpi")


class TrajectoryError(ValueError):
    """A recorded trajectory that cannot be used, with the file (and throw) it came from."""


@dataclass(frozen=True)
class Throw:
    """One recorded flight in the world frame: t (N,) s from its first sample, p (N, 3) m."""

    source: str  # "file:throw"
    t: np.ndarray
    p: np.ndarray
    # the launcher's settings when the file records them (MPI: two angles and three wheel speeds), else None
    launch: tuple[float, ...] | None = None


def to_world(p: np.ndarray, frame: str, table_z: float = MPI_TABLE_Z) -> np.ndarray:
    """Positions (N, 3) from a file's frame into the world frame (DESIGN §2)."""
    if frame == "world":
        return np.asarray(p, float)
    if frame == "mpi":
        p = np.asarray(p, float)
        return np.c_[p[:, 1], C.HALF_LENGTH - p[:, 0], p[:, 2] - table_z]
    raise ValueError(f"frame: expected one of {FRAMES}, got {frame!r}")


def _check(source: str, t: np.ndarray, p: np.ndarray, min_samples: int,
           launch: tuple[float, ...] | None = None) -> Throw:
    if t.ndim != 1 or p.ndim != 2 or p.shape != (t.size, 3):
        raise TrajectoryError(f"{source}: expected time (N,) and positions (N, 3), got {t.shape} and {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        bad = int(np.sum(~np.isfinite(p).all(axis=1) | ~np.isfinite(t)))
        raise TrajectoryError(f"{source}: {bad} sample(s) hold NaN or inf")
    if t.size < min_samples:
        raise TrajectoryError(f"{source}: only {t.size} samples, need at least {min_samples}")
    if np.any(np.diff(t) <= 0):
        raise TrajectoryError(f"{source}: time stamps are not strictly increasing")
    return Throw(source, t - t[0], p, launch)


def load_throws(path: Path | str, frame: str | None = None, table_z: float = MPI_TABLE_Z,
                min_samples: int = 20) -> tuple[list[Throw], list[str]]:
    """(usable throws, one-line errors for the throws that are not) from an HDF5 or CSV file.

    A missing file or a wrong layout raises TrajectoryError; a bad throw is reported and left out.
    """
    path = Path(path)
    if path.is_dir():
        raise TrajectoryError(f"{path}: is a folder; expected an .hdf5 or .csv file")
    if not path.is_file():
        raise TrajectoryError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        raw = _read_hdf5(path)
        frame = frame or "mpi"
    elif suffix == ".csv":
        raw = _read_csv(path)
        frame = frame or "world"
    else:
        raise TrajectoryError(f"{path}: unknown layout (expected .hdf5/.h5 or .csv)")
    throws, errors = [], []
    for name, t, p, launch in raw:
        source = f"{path.name}:{name}"
        try:
            throws.append(_check(source, t, to_world(p, frame, table_z) if p.ndim == 2 and p.shape[-1] == 3
                                 else p, min_samples, launch))
        except TrajectoryError as exc:
            errors.append(str(exc))
    return throws, errors


_Raw = list[tuple[str, np.ndarray, np.ndarray, "tuple[float, ...] | None"]]


def _launch(g) -> tuple[float, ...] | None:
    """The throw's launcher settings if recorded and finite, else None (they only inform the spin prior)."""
    if "launch_param" not in g:
        return None
    lp = np.asarray(g["launch_param"][()], float).ravel()
    return tuple(float(a) for a in lp) if lp.size and np.all(np.isfinite(lp)) else None


def _read_hdf5(path: Path) -> _Raw:
    try:
        import h5py
    except ImportError:
        raise TrajectoryError(f"{path}: reading HDF5 needs h5py (pip install 'spikepingpong[dev]')") from None
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise TrajectoryError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        if "originals" not in f or not isinstance(f["originals"], h5py.Group):
            raise TrajectoryError(f"{path}: wrong layout: expected a group 'originals/<n>/' of throws")
        out = []
        keys = sorted(f["originals"].keys(), key=lambda k: (len(k), k))
        if not keys:
            raise TrajectoryError(f"{path}: wrong layout: 'originals' holds no throws")
        for k in keys:
            g = f["originals"][k]
            if not isinstance(g, h5py.Group) or "time_stamps" not in g or "positions" not in g:
                out.append((k, np.zeros(0), np.zeros((0, 0)), None))  # reported by _check
                continue
            out.append((k, np.asarray(g["time_stamps"][()], float).ravel(), np.asarray(g["positions"][()], float),
                        _launch(g)))
        return out


def unusable_reason(throws: list[Throw]) -> str:
    """Why throws read from a file give no figure: most often a frame mix-up, whose sign shows."""
    if throws and np.median([th.p[-1, 1] - th.p[0, 1] for th in throws]) >= 0:
        return ("the balls never travel towards the robot (-y, the world frame's) and so never cross the "
                "validation plane: is the file in another frame? (--frame mpi for MPI's, where x runs along the "
                "table; a CSV is read in the world frame unless told)")
    return "no fitted flight reaches its validation plane"


def _read_csv(path: Path) -> _Raw:
    try:
        return _read_csv_text(path)
    except UnicodeDecodeError:
        raise TrajectoryError(f"{path}: not a text CSV file (binary content)") from None


def _read_csv_text(path: Path) -> _Raw:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        cols = [c.strip() for c in (reader.fieldnames or [])]
        if not {"t", "x", "y", "z"} <= set(cols):
            raise TrajectoryError(f"{path}: wrong layout: expected a header with t,x,y,z, got {cols}")
        rows: dict[str, list[list[float]]] = {}
        for line_no, row in enumerate(reader, start=2):
            row = {k.strip(): v for k, v in row.items() if k is not None}
            name = (row.get("throw") or "0").strip()
            try:
                rows.setdefault(name, []).append([float(row[c]) for c in ("t", "x", "y", "z")])
            except (TypeError, ValueError):
                raise TrajectoryError(f"{path}: line {line_no} (throw {name}): not four numbers t,x,y,z") from None
    if not rows:
        raise TrajectoryError(f"{path}: no samples")
    return [(k, np.array(v)[:, 0], np.array(v)[:, 1:], None) for k, v in rows.items()]
