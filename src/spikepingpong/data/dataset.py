"""Recorded episodes on disk: the LeRobotDataset v3.0 layout, written with pyarrow, crash-safe.

Layout (format `spikepingpong-episodes` version 1, inside LeRobot's `codebase_version` "v3.0"):

    meta/info.json                              fps, features, totals, path templates (LeRobot v3.0 keys)
    meta/tasks.parquet                          the task texts ("return the ball to region A", ...) as the
                                                table's (pandas) index, `task_index` its one column
    meta/episodes/chunk-000/file-000.parquet    one row per completed episode: LeRobot's columns
                                                (episode_index, tasks, length, data/chunk_index,
                                                data/file_index, dataset_from_index, dataset_to_index)
                                                and ours (the truth, the outcome, the spike label, ...)
    meta/stats.json                             per feature min / max / mean / std / count over all frames
                                                and q01 / q10 / q50 / q90 / q99 (episodes' quantiles,
                                                count-weighted, as LeRobot aggregates them)
    data/chunk-CCC/file-FFF.parquet             the frames: one row per EGM cycle (250 Hz)
    measurements/chunk-CCC/file-FFF.parquet     per camera frame: detection, 3-D point, filter, prediction
    spikes/chunk-CCC/file-FFF.dat (+ .json)     the spike camera's window around the contact (.dat format,
                                                spike/io.py), with its time base and intrinsics

Each episode has its own data file (file index = episode index modulo `chunks_size`), so an episode
is one set of new files. Every file is written to a temporary name and renamed; the episode
table and info.json are rewritten last. The dataset is therefore always what the episode table says:
after a crash in the middle of an episode its files, if any, are not listed and the next writer
overwrites them; every listed episode is intact. A writer may list at intervals (`list_every_s`): the
episodes added since the last listing are then, after a crash, unlisted too, and a session's pending
store (`runtime/parallel.py`) still holds them for --resume.
"""

from __future__ import annotations

import io
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from spikepingpong.atomic import atomic_write_bytes, json_safe
from spikepingpong.data.images import IMAGE_NAMES, ImageColumn

FORMAT = "spikepingpong-episodes"
FORMAT_VERSION = 1
CODEBASE_VERSION = "v3.0"  # LeRobotDataset's layout version
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
MEASUREMENTS_PATH = "measurements/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
SPIKES_PATH = "spikes/chunk-{chunk_index:03d}/file-{file_index:03d}.dat"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
ACCUMULATORS = "stats_sums.json"  # in meta/: the exact running sums behind stats.json
_INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
# LeRobot's quantiles (lerobot.datasets.compute_stats, 0.4.4): each episode's, then their count-weighted mean
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
_PANDAS_INDEX = "__index_level_0__"  # where pyarrow and pandas keep an unnamed index


def _tasks_table(tasks: list[str]) -> pa.Table:
    """meta/tasks.parquet as LeRobot v3.0 writes it (`pd.DataFrame({"task_index": ...}, index=tasks)`): the
    text is the frame's index and `task_index` its column, so that `tasks.iloc[i].name` is task i's text.
    pandas is not needed to write it: the schema carries the metadata pandas reads the index back from."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      _PANDAS_INDEX: pa.array(tasks, pa.string())})
    meta = {"index_columns": [_PANDAS_INDEX],
            "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                                "metadata": {"encoding": "UTF-8"}}],
            "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                         "numpy_type": "int64", "metadata": None},
                        {"name": None, "field_name": _PANDAS_INDEX, "pandas_type": "unicode", "numpy_type": "object",
                         "metadata": None}],
            "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
    return table.replace_schema_metadata({b"pandas": json.dumps(meta).encode()})


def read_tasks(path: Path) -> list[str]:
    """The task texts in task_index order, from LeRobot's layout (the text as the pandas index) or from the
    one this package wrote before it (columns `task_index` and `task`)."""
    t = pq.read_table(path)
    names = t.column_names
    if "task" in names:
        texts = t.column("task").to_pylist()
    else:
        index_cols = []
        meta = (t.schema.metadata or {}).get(b"pandas")
        if meta:
            index_cols = [c for c in json.loads(meta).get("index_columns", []) if isinstance(c, str)]
        col = next((c for c in [*index_cols, _PANDAS_INDEX] if c in names), None)
        if col is None:
            raise DatasetError(f"{path}: no task text (neither a 'task' column nor a pandas index); columns {names}")
        texts = t.column(col).to_pylist()
    if "task_index" not in names:
        return [str(x) for x in texts]
    order = t.column("task_index").to_pylist()
    if sorted(order) != list(range(len(order))):
        raise DatasetError(f"{path}: task_index {order} is not 0..{len(order) - 1}")
    out = [""] * len(order)
    for i, text in zip(order, texts, strict=True):
        out[i] = str(text)
    return out


class DatasetError(ValueError):
    """A dataset folder that cannot be read or appended to as asked."""


def _atomic_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)


def _atomic_table(path: Path, table: pa.Table) -> None:
    buf = io.BytesIO()
    pq.write_table(table, buf)
    _atomic_bytes(path, buf.getvalue())


def _atomic_link(src: Path, dst: Path) -> None:
    """dst becomes src's content, atomically (a hard link where the file system allows, else a copy); src
    stays, so a stop before the episode table is written loses nothing."""
    import shutil
    import tempfile

    if dst.exists() and os.path.samefile(src, dst):  # linked already (a resumed append): rename would do nothing
        return
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".tmp")
    os.close(fd)
    try:
        os.unlink(tmp)
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _atomic_json(path: Path, obj: Any) -> None:
    _atomic_bytes(path, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode())


def _image_array(col: ImageColumn) -> pa.Array:
    """LeRobot's (Hugging Face datasets') `Image` storage: a struct {bytes, path} per row."""
    return pa.StructArray.from_arrays([pa.array(col.row_bytes(), pa.binary()),
                                       pa.array([None] * len(col), pa.string())], names=["bytes", "path"])


def _image_column(col: pa.ChunkedArray | pa.Array, shape: list[int]) -> ImageColumn:
    """An image feature's rows read back: each distinct image once, and which one each row shows."""
    rows = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    data = rows.field("bytes").to_pylist()
    distinct: dict[bytes, int] = {}
    index = np.array([distinct.setdefault(b, len(distinct)) for b in data], np.int64)
    return ImageColumn(list(distinct), index, (int(shape[1]), int(shape[0])))


def _column(values: np.ndarray) -> pa.Array:
    a = np.asarray(values)
    if a.ndim == 1:
        return pa.array(a)
    flat = a.reshape(a.shape[0], -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def _feature(values, names: list[str] | None = None) -> dict:
    if isinstance(values, ImageColumn):
        return {"dtype": "image", "shape": values.shape, "names": IMAGE_NAMES}
    a = np.asarray(values)
    shape = [1] if a.ndim == 1 else list(a.shape[1:])
    kinds = {"f": "float32" if a.dtype == np.float32 else "float64", "i": "int64", "b": "bool"}
    dtype = kinds.get(a.dtype.kind, "string")
    return {"dtype": dtype, "shape": shape, "names": names}


def _locate(episode: int) -> dict[str, int]:
    return {"chunk_index": episode // CHUNKS_SIZE, "file_index": episode % CHUNKS_SIZE}


class EpisodeWriter:
    """Appends episodes to a dataset folder (made if new; continued after its last complete episode).

    It refuses a folder that holds files but is not a complete dataset (no meta/info.json: a copy cut
    short, or someone else's files), and a dataset whose indexed files do not open or do not hold the
    rows its episode table says (`verify`): nothing is ever written over."""

    def __init__(self, root: Path | str, fps: int = 250, robot_type: str = "abb_irb120", names: dict | None = None,
                 list_every_s: float = 0.0):
        """list_every_s: 0 lists each episode in the tables as soon as its files are in; more lists at most
        that often (the tables are rewritten whole, which grows with the dataset), the episodes added
        meanwhile listed at the next one or by `write_meta_if_stale`: a run that stops between leaves them
        unlisted (their files are overwritten by the next writer), so use it where the caller keeps them
        until they are listed, as a session's pending store does."""
        if not list_every_s >= 0:
            raise ValueError(f"list_every_s: expected a number of seconds >= 0, got {list_every_s}")
        self.list_every_s = float(list_every_s)
        self._listed_at = -float("inf")
        self._broken = False
        self.root = Path(root)
        self.fps, self.robot_type = int(fps), robot_type
        self.names = names or {}
        info_path = self.root / "meta" / "info.json"
        self._episodes: list[dict] = []
        # the episode table as columns, each row made JSON-safe once, when it is added: rewriting the table
        # after each episode then costs one conversion in arrow, not a Python pass over every row so far
        # (which, at a few thousand episodes, took as long as the episode itself)
        self._columns: dict[str, list] = {}
        self._tasks: list[str] = []
        self._features: dict | None = None
        self._stats: dict[str, dict[str, Any]] = {}
        self._stale = False
        if info_path.exists():
            ds = EpisodeDataset(self.root)
            problems = verify(self.root)
            if problems:
                raise DatasetError(f"{self.root}: {len(problems)} problem(s) in the recorded episodes, the first: "
                                   f"{problems[0]}; refusing to append (see 'spikepingpong dataset info --check')")
            if ds.info["fps"] != self.fps:
                raise DatasetError(f"{self.root}: recorded at {ds.info['fps']} fps, not {self.fps}")
            self._episodes = ds.episode_rows()
            for e in self._episodes:  # tables written before these LeRobot columns were
                e.setdefault("meta/episodes/chunk_index", 0)
                e.setdefault("meta/episodes/file_index", 0)
            for i, e in enumerate(self._episodes):
                self._add_row(e, i)
            self._tasks = ds.tasks()
            self._features = ds.info["features"]
            self._stats = ds.stats_accumulators()
            # a stop after the episode table and before the rest: the tables after it are behind
            self._stale = ds.sums_rebuilt or ds.info.get("total_episodes") != len(self._episodes)
        else:
            if self.root.exists() and not self.root.is_dir():
                raise DatasetError(f"{self.root}: is a file, not a dataset folder")
            present = sorted(p.name for p in self.root.iterdir() if not p.name.startswith(".")) \
                if self.root.is_dir() else []
            if present:
                raise DatasetError(f"{self.root}: holds files ({', '.join(present[:4])}"
                                   f"{', ...' if len(present) > 4 else ''}) but is not a complete dataset (no "
                                   "meta/info.json); refusing to write over them: choose an empty or new folder")
            self.root.mkdir(parents=True, exist_ok=True)

    @property
    def features(self) -> dict | None:
        """The dataset's features (None before its first episode)."""
        return self._features

    @property
    def episodes(self) -> list[dict]:
        """The episode table's rows so far. Do not modify them: the table is written from the columns each
        row became when it was added, so a later edit of a row would never reach the file."""
        return self._episodes

    @property
    def total_episodes(self) -> int:
        return len(self._episodes)

    @property
    def total_frames(self) -> int:
        return sum(int(e["length"]) for e in self._episodes)

    def add_episode(self, frames: dict[str, np.ndarray], task: str, meta: dict[str, Any],
                    measurements: dict[str, np.ndarray] | None = None, spikes: np.ndarray | None = None,
                    spike_meta: dict | None = None, spikes_file: Path | None = None) -> int:
        """Write one episode; returns its index. `frames` maps feature names to (T, ...) arrays, one row
        per frame (timestamp, s from the episode's start, included); `meta` holds scalars, strings and
        short lists for the episode table. The spike window is `spikes` (T, H, W), or `spikes_file`, a .dat
        file already written (by a worker), linked (or copied) into the dataset and left where it was."""
        if self._broken:
            raise DatasetError(f"{self.root}: this writer was stopped in the middle of an episode; open the "
                               "dataset again (the episodes listed so far are intact)")
        if spikes is not None and spikes_file is not None:
            raise DatasetError("spikes: give the array or the file, not both")
        if "timestamp" not in frames:
            raise DatasetError("frames: a 'timestamp' column (s from the episode's start) is required")
        n = len(frames["timestamp"])
        for k, v in frames.items():
            if len(v) != n:
                raise DatasetError(f"frames[{k!r}]: {len(v)} rows, expected {n} (as 'timestamp')")
        ep = len(self._episodes)
        loc = _locate(ep)
        if task not in self._tasks:
            self._tasks.append(task)
        task_index = self._tasks.index(task)
        start = self.total_frames
        cols: dict[str, np.ndarray] = {
            "timestamp": np.asarray(frames["timestamp"], np.float32), "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, ep, np.int64), "index": np.arange(start, start + n, dtype=np.int64),
            "task_index": np.full(n, task_index, np.int64)}
        cols.update({k: v if isinstance(v, ImageColumn) else np.asarray(v) for k, v in frames.items()
                     if k != "timestamp"})
        features = {k: _feature(v, self.names.get(k)) for k, v in cols.items()}
        if self._features is not None and set(features) != set(self._features):
            raise DatasetError(f"episode {ep}: features {sorted(features)} differ from the dataset's "
                               f"{sorted(self._features)}")
        self._features = self._features or features
        # 1. the episode's own files, each atomically
        _atomic_table(self.root / DATA_PATH.format(**loc),
                      pa.table({k: _image_array(v) if isinstance(v, ImageColumn) else _column(v)
                                for k, v in cols.items()}))
        if measurements is not None:
            _atomic_table(self.root / MEASUREMENTS_PATH.format(**loc),
                          pa.table({k: _column(np.asarray(v)) for k, v in measurements.items()}))
        spike_path = None
        if spikes is not None or spikes_file is not None:
            from spikepingpong.spike.io import write_dat

            spike_path = SPIKES_PATH.format(**loc)
            (self.root / spike_path).parent.mkdir(parents=True, exist_ok=True)
            _atomic_json((self.root / spike_path).with_suffix(".json"), json_safe(spike_meta or {}))
            if spikes_file is not None:
                _atomic_link(Path(spikes_file), self.root / spike_path)
            elif spikes is not None:
                write_dat(self.root / spike_path, spikes)
        # 2. the tables that say which episodes exist, last. The running sums, the columns and the rows change
        # together or the writer is broken: a stop between them (Ctrl-C) leaves state that no listing may
        # write (the episode would count twice once re-appended), so the writer refuses from then on
        self._broken = True
        for k, v in cols.items():
            self._accumulate(k, v)
        row = {"episode_index": ep, "tasks": [task], "length": n, "data/chunk_index": loc["chunk_index"],
               "data/file_index": loc["file_index"], "dataset_from_index": start, "dataset_to_index": start + n,
               "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,  # the one episode table's place
               "measurements_path": MEASUREMENTS_PATH.format(**loc) if measurements is not None else None,
               "spikes_path": spike_path, **meta}
        self._add_row(row, ep)
        self._episodes.append(row)
        self._broken = False
        self._stale = True  # until the tables are written: a stop in the middle of writing them lists it later
        if time.monotonic() - self._listed_at >= self.list_every_s:
            self._write_meta()
        return ep

    def _add_row(self, row: dict, before: int) -> None:
        """Append an episode's row (the `before` rows already in) to the table's columns: a key no earlier
        row had gets a column of nulls for them, a key this row lacks a null."""
        safe = json_safe(row)
        for k in safe:
            if k not in self._columns:
                self._columns[k] = [None] * before
        for k, col in self._columns.items():
            col.append(safe.get(k))

    def write_meta_if_stale(self) -> None:
        """Write the tables if they are behind: episodes added since the last listing (`list_every_s`), a
        listing that was stopped half-way, or a table that a stop left ahead of the stats, sums and info.
        Nothing is written by a writer stopped in the middle of an episode (see `add_episode`)."""
        if self._stale and not self._broken:
            self._write_meta()

    def _accumulate(self, key: str, values) -> None:
        if isinstance(values, ImageColumn):  # per channel, over the pixels of every row's image
            add = values.channel_sums()
            s = self._stats.setdefault(key, {k: np.full(3, np.inf) if k == "min" else np.full(3, -np.inf)
                                             if k == "max" else np.zeros(3) for k in add})
            for k, v in add.items():
                s[k] = np.minimum(s[k], v) if k == "min" else np.maximum(s[k], v) if k == "max" else s[k] + v
            return
        a = np.asarray(values)
        if a.dtype.kind not in "fiub":
            return
        a = a.reshape(len(a), -1).astype(float)
        s = self._stats.setdefault(key, {"n": np.zeros(a.shape[1]), "sum": np.zeros(a.shape[1]),
                                         "sq": np.zeros(a.shape[1]), "min": np.full(a.shape[1], np.inf),
                                         "max": np.full(a.shape[1], -np.inf),
                                         **{q: np.zeros(a.shape[1]) for q in QUANTILES}})
        ok = np.isfinite(a)
        count = ok.sum(0)
        # this episode's quantiles, weighted by its count (their sum over episodes / n: LeRobot's aggregate);
        # the columns without a missing value all in one call, the others one by one
        qs = np.zeros((len(QUANTILES), a.shape[1]))
        full = count == len(a)
        if len(a) and full.any():
            qs[:, full] = np.quantile(a[:, full], list(QUANTILES.values()), axis=0)
        for j in np.flatnonzero(~full & (count > 0)):
            qs[:, j] = np.quantile(a[ok[:, j], j], list(QUANTILES.values()))
        for i, q in enumerate(QUANTILES):
            s[q] = s[q] + count * qs[i]
        s["n"] = s["n"] + count
        s["sum"] = s["sum"] + np.where(ok, a, 0).sum(0)
        s["sq"] = s["sq"] + np.where(ok, a * a, 0).sum(0)
        if len(a):
            s["min"] = np.minimum(s["min"], np.where(ok, a, np.inf).min(0))
            s["max"] = np.maximum(s["max"], np.where(ok, a, -np.inf).max(0))

    def _write_meta(self) -> None:
        _atomic_table(self.root / "meta" / "tasks.parquet", _tasks_table(self._tasks))
        # every row with every column any row has, in the order the keys first appeared (a key that only newer
        # episodes carry is kept, null for the older ones)
        _atomic_table(self.root / EPISODES_PATH, pa.Table.from_pydict(self._columns))
        stats: dict[str, dict[str, Any]] = {}
        for k, s in self._stats.items():
            n = np.maximum(s["n"], 1)
            mean = s["sum"] / n
            std = np.sqrt(np.maximum(s["sq"] / n - mean * mean, 0.0))
            st = {"min": s["min"], "max": s["max"], "mean": mean, "std": std, **{q: s[q] / n for q in QUANTILES}}
            if "images" in s:  # an image: per channel (3, 1, 1) in 0..1, counted in images (LeRobot's form)
                stats[k] = {f: (np.asarray(v) / 255.0).reshape(3, 1, 1).tolist() for f, v in st.items()}
                stats[k]["count"] = [int(s["images"][0])]
            else:
                stats[k] = {f: np.asarray(v).tolist() for f, v in st.items()}
                stats[k]["count"] = s["n"].astype(int).tolist()
        _atomic_json(self.root / "meta" / "stats.json", json_safe(stats))
        # the running sums themselves (JSON keeps a float exactly), so that a writer that continues the
        # dataset (another session, a resumed run) writes the stats a single run would have
        _atomic_json(self.root / "meta" / ACCUMULATORS, {
            "episodes": self.total_episodes,  # the sums cover exactly these (checked when a writer continues)
            "sums": {k: {f: json_safe(np.asarray(v).tolist()) for f, v in s.items()}  # inf (no value yet): null
                     for k, s in self._stats.items()}})
        _atomic_json(self.root / "meta" / "info.json", {
            "codebase_version": CODEBASE_VERSION, "format": FORMAT, "format_version": FORMAT_VERSION,
            "robot_type": self.robot_type, "total_episodes": self.total_episodes, "total_frames": self.total_frames,
            "total_tasks": len(self._tasks), "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": self.fps, "splits": {"train": f"0:{self.total_episodes}"},
            "data_path": DATA_PATH, "video_path": None, "measurements_path": MEASUREMENTS_PATH,
            "spikes_path": SPIKES_PATH, "features": self._features or {},
        })
        self._stale = False
        self._listed_at = time.monotonic()


def verify(root: Path | str) -> list[str]:
    """Every indexed file of a dataset opened and counted: the problems found (empty when sound)."""
    ds = EpisodeDataset(root)
    problems: list[str] = []
    for i, e in enumerate(ds.episode_rows()):
        loc = {"chunk_index": e["data/chunk_index"], "file_index": e["data/file_index"]}
        data = ds.root / ds.info["data_path"].format(**loc)
        try:
            rows = pq.ParquetFile(data).metadata.num_rows
            if rows != e["length"]:
                problems.append(f"episode {i}: {data} holds {rows} rows, the episode table says {e['length']}")
        except (OSError, pa.ArrowException) as exc:
            problems.append(f"episode {i}: {data} does not open ({exc})")
        if e.get("measurements_path"):
            path = ds.root / e["measurements_path"]
            try:
                _ = pq.ParquetFile(path).metadata.num_rows  # opens it and reads its footer
            except (OSError, pa.ArrowException) as exc:
                problems.append(f"episode {i}: {path} does not open ({exc})")
        if e.get("spikes_path"):
            path = ds.root / e["spikes_path"]
            try:
                side = json.loads(path.with_suffix(".json").read_text())
                frame = int(side["height"]) * int(side["width"]) // 8
                size = path.stat().st_size
                if frame <= 0 or size == 0 or size % frame:
                    problems.append(f"episode {i}: {path}: {size} bytes is not whole {side['height']}x"
                                    f"{side['width']} frames")
            except (OSError, ValueError, KeyError) as exc:
                problems.append(f"episode {i}: {path} or its sidecar does not open ({exc})")
    return problems


def recorded_shots(root: Path | str) -> dict[int, set[int]]:
    """{session seed: the shot indices recorded with it} of a dataset (empty when there is none yet)."""
    if not (Path(root) / "meta" / "info.json").exists():
        return {}
    out: dict[int, set[int]] = {}
    for e in EpisodeDataset(root).episode_rows():
        if e.get("session_seed") is not None and e.get("shot") is not None:
            out.setdefault(int(e["session_seed"]), set()).add(int(e["shot"]))
    return out


class EpisodeDataset:
    """Reads a dataset folder: only the episodes its episode table lists."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        info_path = self.root / "meta" / "info.json"
        try:
            self.info = json.loads(info_path.read_text())
        except FileNotFoundError:
            raise DatasetError(f"{self.root}: not a dataset (no meta/info.json)") from None
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{info_path}: not valid JSON ({exc})") from None
        if self.info.get("format") != FORMAT or self.info.get("format_version", 0) > FORMAT_VERSION:
            raise DatasetError(f"{self.root}: format {self.info.get('format')!r} version "
                               f"{self.info.get('format_version')}, expected {FORMAT!r} <= {FORMAT_VERSION}")
        path = self.root / EPISODES_PATH
        self._episodes = pq.read_table(path).to_pylist() if path.exists() else []
        self.sums_rebuilt = False  # set when stats_accumulators had to rebuild the sums from the files

    def __len__(self) -> int:
        return len(self._episodes)

    def episode_rows(self) -> list[dict]:
        return [dict(e) for e in self._episodes]

    def episode(self, i: int) -> dict:
        if not 0 <= i < len(self._episodes):
            raise IndexError(f"episode {i}: the dataset has {len(self._episodes)} episodes")
        return dict(self._episodes[i])

    def tasks(self) -> list[str]:
        path = self.root / "meta" / "tasks.parquet"
        return read_tasks(path) if path.exists() else []

    def frames(self, i: int) -> pa.Table:
        e = self.episode(i)
        loc = {"chunk_index": e["data/chunk_index"], "file_index": e["data/file_index"]}
        t = pq.read_table(self.root / self.info["data_path"].format(**loc))
        if t.num_rows != e["length"]:
            raise DatasetError(f"episode {i}: {t.num_rows} frames on disk, the episode table says {e['length']}")
        return t

    def measurements(self, i: int) -> pa.Table | None:
        e = self.episode(i)
        return pq.read_table(self.root / e["measurements_path"]) if e.get("measurements_path") else None

    def spikes(self, i: int) -> tuple[np.ndarray, dict] | None:
        """(spikes (T, H, W) bool, its sidecar) of episode i, or None when it has no recording."""
        from spikepingpong.spike.io import read_dat

        e = self.episode(i)
        if not e.get("spikes_path"):
            return None
        path = self.root / e["spikes_path"]
        side = json.loads(path.with_suffix(".json").read_text())
        return read_dat(path, side["height"], side["width"]), side

    def images(self, i: int, key: str) -> ImageColumn:
        """An image feature of episode i: its distinct images (JPEG) and the one each row shows."""
        ft = self.info["features"].get(key)
        if ft is None or ft.get("dtype") != "image":
            raise DatasetError(f"{key!r}: not an image feature of this dataset")
        return _image_column(self.frames(i).column(key), ft["shape"])

    def array(self, i: int, key: str) -> np.ndarray:
        """One feature of episode i as an array (T, ...); an image feature as (T, H, W, 3) uint8 RGB."""
        if self.info["features"].get(key, {}).get("dtype") == "image":
            from spikepingpong.data.images import decode

            col = self.images(i, key)
            distinct = [decode(b) for b in col.images]
            return np.stack([distinct[j] for j in col.index]) if len(col) else np.zeros((0, *col.shape), np.uint8)
        col = self.frames(i).column(key)
        if pa.types.is_fixed_size_list(col.type):
            return np.asarray(col.combine_chunks().flatten()).reshape(len(col), col.type.list_size)
        return np.asarray(col)

    def _rebuilt_sums(self) -> dict[str, dict[str, Any]]:
        """The running sums recomputed from every listed episode's frames, in episode order (as a writer
        accumulates them)."""
        w = EpisodeWriter.__new__(EpisodeWriter)
        w._stats = {}
        for i in range(len(self._episodes)):
            t = self.frames(i)
            for name in t.column_names:
                col = t.column(name)
                ft = self.info["features"].get(name, {})
                if ft.get("dtype") == "image":
                    w._accumulate(name, _image_column(col, ft["shape"]))
                    continue
                a = (np.asarray(col.combine_chunks().flatten()).reshape(len(col), col.type.list_size)
                     if pa.types.is_fixed_size_list(col.type) else np.asarray(col))
                w._accumulate(name, a)
        return w._stats

    def stats_accumulators(self) -> dict[str, dict[str, Any]]:
        """The running sums behind meta/stats.json, so that a writer can continue them."""
        out: dict[str, dict[str, Any]] = {}
        exact = self.root / "meta" / ACCUMULATORS
        if exact.exists():
            data = json.loads(exact.read_text())
            if (not isinstance(data, dict) or data.get("episodes") != len(self._episodes)
                    or any(q not in v for v in data.get("sums", {}).values() for q in QUANTILES)):
                # cut short between the episode table and the sums, or sums from before the quantiles
                self.sums_rebuilt = True
                return self._rebuilt_sums()
            empty = {"min": np.inf, "max": -np.inf}
            return {k: {f: np.array([empty.get(f, 0.0) if x is None else x for x in v], float) for f, v in s.items()}
                    for k, s in data["sums"].items()}
        if not self._episodes:
            return out
        # a dataset from before the sums were kept: rebuilt, exactly, from its frames
        self.sums_rebuilt = True
        return self._rebuilt_sums()


def describe(root: Path | str, check: bool = False) -> dict:
    """A dataset's summary: its size, its features, and its episodes' outcomes and labels; with
    `check`, the problems `verify` finds."""
    ds = EpisodeDataset(root)
    rows = ds.episode_rows()
    outcomes: dict[str, int] = {}
    for e in rows:
        outcomes[str(e.get("outcome"))] = outcomes.get(str(e.get("outcome")), 0) + 1
    spikes = sum(1 for e in rows if e.get("spikes_path"))
    labels = 0
    for e in rows:
        spike = e.get("spike")
        if isinstance(spike, str):
            spike = json.loads(spike)
        labels += bool(spike and spike.get("ok"))
    info = ds.info
    return {"path": str(ds.root), "format": f"{info['format']} v{info['format_version']}",
            "codebase_version": info["codebase_version"], "fps": info["fps"], "episodes": info["total_episodes"],
            "frames": info["total_frames"], "tasks": ds.tasks(), "features": sorted(info["features"]),
            "outcomes": outcomes, "spike_recordings": spikes, "spike_labels": labels,
            "images": {k: f["shape"] for k, f in info["features"].items() if f.get("dtype") == "image"},
            **({"problems": verify(root)} if check else {})}
