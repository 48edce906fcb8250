"""The camera model: the RGB-D camera's frames without rendering them, for mass data collection.

`ModelCamera` delivers the same `Frame` stream as `RgbdCamera` (60 Hz exposures, 30 ms latency, the
same drop rate, drawn first from the same generator) but no images: each frame carries the measurement
the detector and the depth image would have given (`interfaces.BallMeasurement`): the ball's projected
centre, image radius and centre depth plus an error, or a miss. The errors and the misses are drawn from
distributions measured on the rendered pipeline (`CameraErrorModel`, fitted by `spikepingpong train
camera-model` and shipped as `sim/models/camera_model.json`):

- the joint error (du, dv, dr px, dz m) of a detection, resampled from the rendered pipeline's own
  residuals in the bin of the ball's motion blur (its image displacement over the exposure) and of its
  distance from the camera, so that their shape, tails and correlations carry over;
- the miss rate (no detection, or no depth under it) per bin of blur and of the share of the ball's
  disc the arm or paddle hides (ray cast here over the ball's few pixels, not rendered).

A ball out of the image, behind the camera, or not yet launched is not found. `bench camera-model`
compares the two paths on the same shots; the model path is meant for data only where they agree.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.interfaces import BallMeasurement, Frame
from spikepingpong.sim.camera import CameraConfig, Capsule, Disc, RgbdCamera, _ray_capsule, _segment_gap

SHIPPED = Path(__file__).resolve().parent / "models" / "camera_model.json"
BLUR_EDGES_PX = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, np.inf)  # the ball's image shift over the exposure
DIST_EDGES_M = (0.0, 1.5, 2.0, 2.2, 2.4, 2.6, 2.8, 3.2, 4.0, np.inf)  # its centre's depth along the optical axis
OCCLUSION_EDGES = (0.0, 1e-9, 0.25, 0.5, 0.75, 1.0 + 1e-9)  # the share of its disc hidden by the arm
MIN_BIN = 20  # residuals a bin needs of its own; fewer, and its blur neighbours' are pooled in


class CameraModelError(ValueError):
    """A camera-model file that cannot be used (missing, malformed, or for another camera)."""


def _bin(x: float, edges) -> int:
    return int(min(max(np.searchsorted(edges, x, side="right") - 1, 0), len(edges) - 2))


@dataclass
class CameraErrorModel:
    """Residual samples per (blur, distance) bin, (n, 4): du, dv, dr px and dz m; miss rates per (blur,
    occlusion) bin; and where they came from."""

    residuals: dict[tuple[int, int], np.ndarray]
    miss_rate: np.ndarray  # (blur bins, occlusion bins)
    camera: dict  # the CameraConfig it was measured with (its size, focal length and pose)
    provenance: dict = field(default_factory=dict)

    def sample(self, rng: np.random.Generator, blur_px: float, z_m: float) -> np.ndarray:
        """One (du, dv, dr, dz) drawn from the bin of this blur and distance (pooled when thin)."""
        b, d = _bin(blur_px, BLUR_EDGES_PX), _bin(z_m, DIST_EDGES_M)
        pool = self.residuals.get((b, d))
        if pool is None or len(pool) < MIN_BIN:  # thin bin: add the nearest blur bins at this distance, then any
            parts: list[np.ndarray] = []
            for bb in sorted(range(len(BLUR_EDGES_PX) - 1), key=lambda x: abs(x - b)):
                if (bb, d) in self.residuals:
                    parts.append(self.residuals[(bb, d)])
                    if sum(len(x) for x in parts) >= MIN_BIN:
                        break
            pool = np.concatenate(parts) if sum(len(x) for x in parts) >= MIN_BIN \
                else np.concatenate(list(self.residuals.values()))
        return pool[int(rng.integers(len(pool)))]

    def p_miss(self, blur_px: float, occlusion: float) -> float:
        return float(self.miss_rate[_bin(blur_px, BLUR_EDGES_PX), _bin(occlusion, OCCLUSION_EDGES)])

    # -- files ------------------------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {"format": "spikepingpong-camera-model", "version": 1, "blur_edges_px": list(BLUR_EDGES_PX[:-1]),
                "dist_edges_m": list(DIST_EDGES_M[:-1]), "occlusion_edges": list(OCCLUSION_EDGES[:-1]),
                "residuals": [{"blur_bin": b, "dist_bin": d, "samples": np.round(r, 6).tolist()}
                              for (b, d), r in sorted(self.residuals.items())],
                "miss_rate": self.miss_rate.tolist(), "camera": self.camera, "provenance": self.provenance}

    @staticmethod
    def load(path: Path | str = SHIPPED) -> CameraErrorModel:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CameraModelError(f"{path}: no camera model; fit one with 'spikepingpong train camera-model'") \
                from None
        except (OSError, json.JSONDecodeError) as exc:
            raise CameraModelError(f"{path}: not a camera model ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != "spikepingpong-camera-model":
            kind = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise CameraModelError(f"{path}: not a camera model (format {kind!r})")
        if (data.get("blur_edges_px") != list(BLUR_EDGES_PX[:-1]) or data.get("dist_edges_m") != list(DIST_EDGES_M[:-1])
                or data.get("occlusion_edges") != list(OCCLUSION_EDGES[:-1])):
            raise CameraModelError(f"{path}: fitted on other bins than this version uses; fit it again")
        try:
            res = {(int(r["blur_bin"]), int(r["dist_bin"])): np.asarray(r["samples"], float).reshape(-1, 4)
                   for r in data["residuals"] if len(r["samples"])}
            miss = np.asarray(data["miss_rate"], float)
        except (KeyError, TypeError, ValueError) as exc:
            raise CameraModelError(f"{path}: malformed camera model ({exc})") from None
        if not res or miss.shape != (len(BLUR_EDGES_PX) - 1, len(OCCLUSION_EDGES) - 1) \
                or not np.all((miss >= 0) & (miss <= 1)) or not all(np.all(np.isfinite(r)) for r in res.values()):
            raise CameraModelError(f"{path}: malformed camera model (empty, or rates outside [0, 1], or NaN)")
        return CameraErrorModel(res, miss, dict(data.get("camera", {})), dict(data.get("provenance", {})))


def camera_signature(cfg: CameraConfig) -> dict:
    """What a camera model depends on: the image size, the focal length, the pose, the exposure."""
    return {"width": cfg.width, "height": cfg.height, "f_px": cfg.f_px, "position": list(cfg.position),
            "look_at": list(cfg.look_at), "exposure_s": cfg.exposure_s}


def blur_px(camera: RgbdCamera, ball_at, t: float) -> float:
    """The ball's image displacement (px) over the exposure centred at t (0 when either end has no ball)."""
    half = 0.5 * camera.config.exposure_s
    a, b = ball_at(t - half), ball_at(t + half)
    if a is None or b is None:
        return 0.0
    pa, pb = camera.project(np.asarray(a)), camera.project(np.asarray(b))
    return float(np.hypot(pb[0] - pa[0], pb[1] - pa[1]))


def occlusion(camera: RgbdCamera, p: np.ndarray, objects, prune: bool = True) -> float:
    """The share of the ball's disc (centre p, world m) that the objects (Disc, Capsule) hide: rays cast
    through the pixels its sphere can cover, each object's distance against the ball's (prune: not for
    an object too far from the line of sight to hide any of it; the same share either way)."""
    win = camera._window(p, C.BALL_RADIUS)
    if win is None or not objects:
        return 0.0
    rays, o = camera.rays(1)
    oc = o - p
    # a ray that meets the ball runs inside the cone the sphere subtends, and up to the ball it stays within
    # `reach` of the segment from the camera to the ball's centre: an object farther from that segment hides
    # none of the disc, and its rays are not cast (none at all when no object is that near)
    axis = float(np.sqrt(oc @ oc))
    reach = C.BALL_RADIUS * axis / math.sqrt(axis * axis - C.BALL_RADIUS ** 2) if axis > C.BALL_RADIUS else np.inf
    near = []
    for obj in objects:
        if prune and isinstance(obj, Disc | Capsule) and np.isfinite(reach):
            a, b_ = (obj.centre, obj.centre) if isinstance(obj, Disc) else (obj.a, obj.b)
            gap = _segment_gap(np.ascontiguousarray(a, np.float64), np.ascontiguousarray(b_, np.float64),
                               np.ascontiguousarray(o, np.float64), np.ascontiguousarray(p, np.float64))
            if gap > obj.radius + reach + 1e-6:
                continue
        near.append(obj)
    if not near:
        return 0.0
    d = rays[win[0], win[1], 0, :].reshape(-1, 3)
    b = d @ oc
    h = b * b - (oc @ oc - C.BALL_RADIUS ** 2)
    ball = h >= 0
    if not ball.any():
        return 0.0
    d = d[ball]
    t_ball = -b[ball] - np.sqrt(h[ball])
    hidden = np.zeros(len(d), bool)
    for obj in near:
        if isinstance(obj, Disc):
            n = np.asarray(obj.normal, float)
            centre = np.asarray(obj.centre, float)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = ((centre - o) @ n) / (d @ n)
            q = o + np.where(np.isfinite(s), s, 0.0)[:, None] * d - centre
            dist = np.where((s > 0) & (np.einsum("ij,ij->i", q, q) <= obj.radius ** 2), s, np.inf)
        elif isinstance(obj, Capsule):
            dist = _ray_capsule(o, d, obj)
        else:
            continue
        hidden |= dist < t_ball
    return float(hidden.mean())


class ModelCamera:
    """The camera model, in place of an `RgbdCamera` (the same config, pose, `rng` and `capture`)."""

    def __init__(self, model: CameraErrorModel, config: CameraConfig | None = None,
                 rng: np.random.Generator | None = None):
        self.config = config or CameraConfig()
        if model.camera and model.camera != camera_signature(self.config):
            raise CameraModelError("the camera model was measured on another camera (size, focal length, pose or "
                                   "exposure); fit it again for this one")
        self.model = model
        self.rng = rng if rng is not None else np.random.default_rng(0)
        # the noise of images drawn on demand (Frame.render): a stream apart from the measurements', so that
        # asking for an image changes nothing else (a session seeds it per shot)
        self.render_rng = np.random.default_rng([0, 6])
        self._geometry = RgbdCamera(self.config)  # projection, the pose, rays for occlusion, on-demand images
        self.T_world_cam = self._geometry.T_world_cam
        self._empty = (np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0), np.float32))

    def project(self, p_world: np.ndarray) -> np.ndarray:
        return self._geometry.project(p_world)

    def measure(self, t_exposure: float, ball_at, objects=()) -> BallMeasurement:
        """What the detector and the depth image would report for the exposure centred at t_exposure."""
        cfg = self.config
        p = ball_at(t_exposure)
        if p is None:
            return BallMeasurement(False)
        p = np.asarray(p, float)
        u, v, z = self.project(p)
        if not (z > 0.05 and 0 <= u < cfg.width and 0 <= v < cfg.height):
            return BallMeasurement(False)
        blur = blur_px(self._geometry, ball_at, t_exposure)
        hid = occlusion(self._geometry, p, objects)
        if self.rng.random() < self.model.p_miss(blur, hid):
            return BallMeasurement(False)
        du, dv, dr, dz = self.model.sample(self.rng, blur, z)
        r = cfg.f_px * C.BALL_RADIUS / z
        return BallMeasurement(True, float(u + du), float(v + dv), float(max(r + dr, 0.5)), float(z + dz))

    def capture(self, t_exposure: float, ball_at, sub_samples: int = 5, objects=()) -> Frame | None:
        """The frame exposed around t_exposure, or None when dropped (`RgbdCamera.capture`'s contract)."""
        if self.rng.random() < self.config.drop_probability:
            return None
        ball = self.measure(t_exposure, ball_at, objects)
        bgr, depth = self._empty
        objects = tuple(objects)

        def render() -> np.ndarray:
            # the colour image on demand (a vision policy's decision frame), as the rendered camera draws it;
            # its noise windows from render_rng (the pool itself is the geometry camera's fixed one)
            return self._geometry.expose(t_exposure, ball_at, sub_samples, objects, rng=self.render_rng)[0]

        return Frame(bgr, depth, t_exposure, t_exposure + self.config.latency_s, ball=ball, render=render)
