"""Recorded RGB-D frames played back through the `Camera` protocol, so that the whole perception path
(detector, depth, 3-D point, filter, predictor) runs on recorded data without a device.

Two sources:

- A frames folder (written by `FrameFolderWriter`: from a RealSense with `spikepingpong cameras record`,
  or from the simulator), the full perception path:

      camera.json     {"format": "spikepingpong-frames", "version": 1, "width", "height", "K" (3x3 px),
                       "dist" (OpenCV order), "depth_scale_m" (m per depth unit), "T_world_cam" (4x4, the
                       ArUco pose, or null), "source"}
      frames.csv      index, t_exposure_s, t_arrival_s, color, depth (file names under the folder)
      color/NNNNNN.png    8-bit BGR, lossless
      depth/NNNNNN.png    16-bit depth along the optical axis in depth units (0: no depth), aligned to colour

  (the depth layout of a RealSense z16 stream; TUM RGB-D keeps its depth the same way, at its own scale).
- A dataset recorded by `collect`: its per-frame measurements (the detector's pixel and the 3-D point)
  as `BallMeasurement`s, so the filter and the predictor run again on what was measured; with the
  camera's pose from the episode row.

Every file is written atomically, and frames.csv when the recording closes (also on Ctrl-C, leaving the
`with` block): a folder it lists holds every frame whole; a recording killed before it closed has no
frames.csv and is refused as cut short. The images are encoded and written on two threads (OpenCV
releases the GIL), so that a 60 Hz camera is kept up with.
"""

from __future__ import annotations

import csv
import io
import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spikepingpong.atomic import atomic_write_bytes, atomic_write_json
from spikepingpong.interfaces import BallMeasurement, Frame

FORMAT = "spikepingpong-frames"
VERSION = 1
DEPTH_SCALE_M = 1e-4  # m per unit: 0.1 mm, to 6.55 m (a RealSense D4xx writes 1 mm units by default)


class ReplayError(ValueError):
    """A recording that cannot be played back as asked."""


@dataclass(frozen=True)
class RecordedFrame:
    t_exposure: float
    t_arrival: float
    color: str | None = None  # file names in the folder
    depth: str | None = None
    ball: BallMeasurement | None = None


class FrameFolderWriter:
    """Writes frames into a frames folder; `close()` (or leaving the `with`) writes frames.csv."""

    def __init__(self, folder: Path | str, K: np.ndarray, width: int, height: int, dist=None,
                 depth_scale_m: float = DEPTH_SCALE_M, T_world_cam: np.ndarray | None = None, source: str = ""):
        self.folder = Path(folder)
        if self.folder.exists() and any(self.folder.iterdir()):
            raise ReplayError(f"{self.folder}: not empty; record frames into a new folder")
        if not (np.isfinite(depth_scale_m) and depth_scale_m > 0):
            raise ReplayError(f"depth_scale_m: expected a positive scale, got {depth_scale_m}")
        (self.folder / "color").mkdir(parents=True, exist_ok=True)
        (self.folder / "depth").mkdir(parents=True, exist_ok=True)
        self.width, self.height, self.depth_scale_m = int(width), int(height), float(depth_scale_m)
        atomic_write_json(self.folder / "camera.json", {
            "format": FORMAT, "version": VERSION, "width": self.width, "height": self.height,
            "K": np.asarray(K, float).tolist(),
            "dist": np.zeros(5).tolist() if dist is None else [float(x) for x in dist],
            "depth_scale_m": self.depth_scale_m, "source": source,
            "T_world_cam": None if T_world_cam is None else np.asarray(T_world_cam, float).tolist()})
        self.rows: list[tuple[int, float, float, str, str]] = []
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="frame-writer")
        self._pending: list = []

    def _write(self, i: int, name: str, img: np.ndarray) -> None:
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise ReplayError(f"frame {i}: PNG encoding failed")
        atomic_write_bytes(self.folder / name, buf.tobytes())

    def add(self, frame: Frame) -> None:
        i = len(self.rows)
        bgr, depth = np.asarray(frame.bgr), np.asarray(frame.depth, float)
        if bgr.shape != (self.height, self.width, 3) or bgr.dtype != np.uint8:
            raise ReplayError(f"frame {i}: colour {bgr.shape} {bgr.dtype}, expected ({self.height}, {self.width}, 3) "
                              "uint8")
        if depth.shape != (self.height, self.width):
            raise ReplayError(f"frame {i}: depth {depth.shape}, expected ({self.height}, {self.width})")
        if not (np.isfinite(frame.t_exposure) and np.isfinite(frame.t_arrival)):
            raise ReplayError(f"frame {i}: non-finite times ({frame.t_exposure}, {frame.t_arrival})")
        units = np.where(np.isfinite(depth) & (depth > 0), np.round(depth / self.depth_scale_m), 0)
        units = np.where(units > 65535, 0, units).astype(np.uint16)  # beyond the range: no depth, as a sensor
        c, d = f"color/{i:06d}.png", f"depth/{i:06d}.png"
        for name, img in ((c, bgr.copy()), (d, units)):
            self._pending.append(self._pool.submit(self._write, i, name, img))
        self.rows.append((i, float(frame.t_exposure), float(frame.t_arrival), c, d))
        done = [f for f in self._pending if f.done()]
        for f in done:
            f.result()  # a failed write is raised here, not lost
        self._pending = [f for f in self._pending if not f.done()]

    def close(self) -> None:
        for f in self._pending:
            f.result()
        self._pending = []
        self._pool.shutdown(wait=True)
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["index", "t_exposure_s", "t_arrival_s", "color", "depth"])
        for r in self.rows:
            w.writerow([r[0], repr(r[1]), repr(r[2]), r[3], r[4]])
        atomic_write_bytes(self.folder / "frames.csv", buf.getvalue().encode())

    def __enter__(self) -> FrameFolderWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ReplayCamera:
    """Plays recorded frames: `read(now)` hands over, once each and oldest first, the frames that had
    arrived by `now` on the recording's clock shifted to start at `start` (the first frame's exposure
    time becomes `start`). `K`, `dist`, `width`, `height` and `T_world_cam` (or None) describe the camera."""

    def __init__(self, frames: list[RecordedFrame], K: np.ndarray, width: int, height: int, dist=None,
                 T_world_cam: np.ndarray | None = None, folder: Path | None = None,
                 depth_scale_m: float = DEPTH_SCALE_M, start: float | None = None):
        if not frames:
            raise ReplayError("the recording holds no frames")
        times = np.array([[f.t_exposure, f.t_arrival] for f in frames])
        if not np.all(np.isfinite(times)) or np.any(times[:, 1] < times[:, 0]) or np.any(np.diff(times[:, 1]) < 0):
            raise ReplayError("frame times: expected finite exposure times, each frame arriving after its exposure "
                              "and in order of arrival")
        self.frames = frames
        self.K = np.asarray(K, float)
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, float)
        self.width, self.height = int(width), int(height)
        self.T_world_cam = None if T_world_cam is None else np.asarray(T_world_cam, float)
        self.folder, self.depth_scale_m = folder, float(depth_scale_m)
        self.shift = 0.0 if start is None else float(start) - frames[0].t_exposure
        self._next = 0

    @classmethod
    def from_folder(cls, folder: Path | str, start: float | None = None) -> ReplayCamera:
        folder = Path(folder)
        try:
            meta = json.loads((folder / "camera.json").read_text())
            if meta.get("format") != FORMAT or meta.get("version") != VERSION:
                raise ReplayError(f"{folder}: not a frames folder of version {VERSION} (camera.json says "
                                  f"{meta.get('format')!r} v{meta.get('version')})")
            with open(folder / "frames.csv", newline="") as f:
                rows = list(csv.DictReader(f))
            frames = [RecordedFrame(float(r["t_exposure_s"]), float(r["t_arrival_s"]), r["color"], r["depth"])
                      for r in rows]
            K = np.asarray(meta["K"], float).reshape(3, 3)
        except FileNotFoundError as exc:
            raise ReplayError(f"{folder}: not a frames folder ({Path(exc.filename).name} is missing; a recording "
                              "that was cut short before it closed has no frames.csv)") from None
        except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
            if isinstance(exc, ReplayError):
                raise
            raise ReplayError(f"{folder}: camera.json or frames.csv does not read ({exc!r})") from None
        T = meta.get("T_world_cam")
        return cls(frames, K, meta["width"], meta["height"], meta.get("dist"), None if T is None else np.asarray(T),
                   folder, float(meta.get("depth_scale_m", DEPTH_SCALE_M)), start)

    @classmethod
    def from_dataset(cls, root: Path | str, episode: int, start: float | None = None) -> ReplayCamera:
        """The measurements of one recorded episode, as a camera that measured the ball itself."""
        from spikepingpong.data.dataset import EpisodeDataset

        ds = EpisodeDataset(root)
        row = ds.episode(episode)
        cam = row.get("camera_calibration")
        if isinstance(cam, str):
            cam = json.loads(cam)
        if not cam or cam.get("T_world_cam") is None:
            raise ReplayError(f"{root}: episode {episode} does not record the camera's intrinsics and pose (a dataset "
                              "from an older version); record it again")
        m = ds.measurements(episode)
        if m is None:
            raise ReplayError(f"{root}: episode {episode} has no measurements to replay")

        def col(name: str) -> np.ndarray:
            c = m.column(name)
            return np.asarray(c.combine_chunks().flatten()).reshape(len(c), -1) if hasattr(c.type, "list_size") \
                else np.asarray(c)

        T = np.asarray(cam["T_world_cam"], float)
        T_cw = np.linalg.inv(T)
        pix, pm, found = col("pixel"), col("p_measured"), col("detected").astype(bool)
        frames = []
        for i in range(m.num_rows):
            ball = BallMeasurement(False)
            if found[i] and np.all(np.isfinite(pm[i])):
                z = float((T_cw[:3, :3] @ pm[i] + T_cw[:3, 3])[2])
                ball = BallMeasurement(True, float(pix[i, 0]), float(pix[i, 1]), float(pix[i, 2]), z)
            frames.append(RecordedFrame(float(col("t_exposure")[i]), float(col("t_arrival")[i]), ball=ball))
        return cls(frames, np.asarray(cam["K"], float), cam["width"], cam["height"], cam.get("dist"), T, start=start)

    def __len__(self) -> int:
        return len(self.frames)

    def intrinsics(self):
        from spikepingpong.perception.calibration import Intrinsics

        return Intrinsics(self.K, self.dist, self.width, self.height)

    def _load(self, f: RecordedFrame) -> Frame:
        t_exp, t_arr = f.t_exposure + self.shift, f.t_arrival + self.shift
        if f.ball is not None or f.color is None or self.folder is None:
            empty = np.zeros((0, 0, 3), np.uint8)
            return Frame(empty, np.zeros((0, 0), np.float32), t_exp, t_arr, f.ball)
        bgr = cv2.imread(str(self.folder / f.color), cv2.IMREAD_COLOR)
        units = cv2.imread(str(self.folder / f.depth), cv2.IMREAD_UNCHANGED)
        if bgr is None or units is None:
            raise ReplayError(f"{self.folder}: frame {f.color} or {f.depth} does not open")
        if bgr.shape[:2] != (self.height, self.width) or units.shape != (self.height, self.width):
            raise ReplayError(f"{self.folder}: frame {f.color} is {bgr.shape[:2]}, the camera "
                              f"{self.height}x{self.width}")
        depth = units.astype(np.float32) * np.float32(self.depth_scale_m)
        depth[units == 0] = np.nan  # no depth, as the rendered camera marks it
        return Frame(bgr, depth, t_exp, t_arr)

    def read(self, now: float) -> list[Frame]:
        out = []
        while self._next < len(self.frames) and self.frames[self._next].t_arrival + self.shift <= now + 1e-12:
            out.append(self._load(self.frames[self._next]))
            self._next += 1
        return out

    @property
    def done(self) -> bool:
        return self._next >= len(self.frames)

    def rewind(self) -> None:
        self._next = 0


def replay_perception(camera: ReplayCamera, T_world_cam: np.ndarray | None = None, predictor: str = "system1",
                      detector=None) -> list:
    """Every frame of the recording through the controller's perception (the detector or the recorded
    measurement, the 3-D point, the filter, the hit predictor), in order of arrival, as FrameRecords. The arm
    is not driven: a plan is made as it would be, and nothing is sent."""
    from spikepingpong.control.strike import READY_Q
    from spikepingpong.runtime.controller import Controller, ControllerConfig

    T = camera.T_world_cam if T_world_cam is None else np.asarray(T_world_cam, float)
    if T is None:
        raise ReplayError("the recording has no camera pose (T_world_cam): calibrate it on the ArUco board "
                          "('spikepingpong calibrate') and pass the pose")
    ctrl = Controller(camera.intrinsics(), T, ControllerConfig(predictor=predictor), detector=detector)
    ctrl.reset(READY_Q, "A")
    camera.rewind()
    records = []
    for f in camera.frames:
        for frame in camera.read(f.t_arrival + camera.shift):
            records.append(ctrl.on_frame(frame, frame.t_arrival))
    return records
