"""A RealSense D455-like RGB-D camera over the simulated world: a real image of the scene.

Analytic ray casting, one ray per pixel (2 x 2 for calibration images): the table (blue, with its
white lines), the net, the floor, the walls, the ball (orange), the paddle's blade (a disc) and the
arm's links (capsules) when given, and the ArUco board when asked for. The ball's coverage is
analytic (its projected disc) and averaged over the exposure, which blurs it along its motion.
Colour noise, depth noise that grows with distance (sigma = 1 mm + 1 mm / m^2 x Z^2), a frame
latency, and dropped frames. Each frame carries the time
its exposure was centred on and the time it is delivered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spikepingpong import constants as C
from spikepingpong import markers as M
from spikepingpong._jit import njit
from spikepingpong.geometry import look_at
from spikepingpong.interfaces import Frame

TABLE_RGB = np.array([18, 70, 130], float)
LINE_RGB = np.array([235, 235, 235], float)
NET_RGB = np.array([60, 60, 60], float)
FLOOR_RGB = np.array([95, 90, 85], float)
WALL_RGB = np.array([150, 150, 145], float)
BALL_RGB = np.array([250, 130, 20], float)  # an orange ball
BLADE_RGB = np.array([165, 30, 30], float)
EDGE_LINE = 0.02  # m, the side and end lines (ITTF 2.1.3.1)
CENTRE_LINE = 0.003  # m (ITTF 2.1.3.2)


@dataclass(frozen=True)
class CameraConfig:
    """D455-like: 640 x 480 at 60 Hz; f = 385 px (~87 deg horizontal field of view)."""

    width: int = 640
    height: int = 480
    f_px: float = 385.0
    rate_hz: float = 60.0
    exposure_s: float = 0.002
    latency_s: float = 0.030  # from mid-exposure to delivery
    drop_probability: float = 0.01
    colour_noise: float = 3.0  # grey levels, per channel
    depth_noise_m: float = 0.001  # at 0 m ...
    depth_noise_per_m2: float = 0.001  # ... plus this times Z^2
    position: tuple[float, float, float] = (2.3, -0.3, 1.5)  # m, beside the table: it sees both halves
    look_at: tuple[float, float, float] = (0.0, -0.1, 0.1)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.f_px, 0.0, self.width / 2], [0.0, self.f_px, self.height / 2], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Disc:
    """A flat disc (the paddle's blade) in the world: centre (3,) m, unit normal (3,), radius m, rgb."""

    centre: np.ndarray
    normal: np.ndarray
    radius: float
    rgb: tuple[float, float, float] = tuple(BLADE_RGB)


@dataclass(frozen=True)
class Capsule:
    """A segment a-b (world, m) swept by a sphere of `radius` (an arm link), rgb."""

    a: np.ndarray
    b: np.ndarray
    radius: float
    rgb: tuple[float, float, float] = (230.0, 120.0, 40.0)


@njit(cache=True, error_model="numpy")
def _ray_capsule_kernel(o: np.ndarray, d: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float,
                        out: np.ndarray) -> None:
    """out[i]: the distance along unit ray d[i] from o to the capsule a-b of `radius`; inf where missed.
    The body: the ray against the infinite cylinder, kept where its foot falls between a and b; else the
    sphere at the end on that side (the first hit along the ray)."""
    ba0, ba1, ba2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    oa0, oa1, oa2 = o[0] - a[0], o[1] - a[1], o[2] - a[2]
    baba = ba0 * ba0 + ba1 * ba1 + ba2 * ba2
    baoa = ba0 * oa0 + ba1 * oa1 + ba2 * oa2
    oaoa = oa0 * oa0 + oa1 * oa1 + oa2 * oa2
    r2 = radius * radius
    for i in range(d.shape[0]):
        d0, d1, d2 = d[i, 0], d[i, 1], d[i, 2]
        bard = d0 * ba0 + d1 * ba1 + d2 * ba2
        rdoa = d0 * oa0 + d1 * oa1 + d2 * oa2
        qa = baba - bard * bard
        qb = baba * rdoa - baoa * bard
        qc = baba * oaoa - baoa * baoa - r2 * baba
        h = qb * qb - qa * qc
        t = (-qb - math.sqrt(h if h >= 0 else 0.0)) / qa  # NaN or inf along the axis (qa = 0): not the body
        y = baoa + t * bard  # the foot of the hit along a-b, times |ba|
        if h >= 0 and y > 0 and y < baba and t > 0:
            out[i] = t
            continue
        best = np.inf
        for end in range(2):  # the round ends: the sphere at a (y <= 0) or at b (y >= |ba|^2)
            c = a if end == 0 else b
            if not (y <= 0 if end == 0 else y >= baba):
                continue
            oc0, oc1, oc2 = o[0] - c[0], o[1] - c[1], o[2] - c[2]
            b2 = d0 * oc0 + d1 * oc1 + d2 * oc2
            h2 = b2 * b2 - (oc0 * oc0 + oc1 * oc1 + oc2 * oc2 - r2)
            t2 = -b2 - math.sqrt(h2 if h2 >= 0 else 0.0)
            if h2 >= 0 and t2 > 0 and t2 < best:
                best = t2
        out[i] = best


@njit(cache=True)
def _segment_gap(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> float:
    """The least distance between segments p1-q1 and p2-q2 (either may be a point): the closest points'
    parameters clamped to the segments (Ericson, Real-Time Collision Detection, 5.1.9)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = d1 @ d1
    e = d2 @ d2
    f = d2 @ r
    if a <= 1e-18 and e <= 1e-18:
        s = t = 0.0
    elif a <= 1e-18:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1 @ r
        if e <= 1e-18:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1 @ d2
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-18 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    g = p1 + s * d1 - (p2 + t * d2)
    return math.sqrt(g @ g)


def _ray_capsule(o: np.ndarray, d: np.ndarray, cap: Capsule) -> np.ndarray:
    """Distance along unit rays d (N, 3) from o to a capsule; inf where missed (compiled: the numpy version
    cost 90 us for the few hundred rays of a ball's window, asked for each arm link at every frame)."""
    out = np.empty(d.shape[0])
    # contiguous arrays only (a link's ends are slices of a transform): one compiled version, made with the camera
    _ray_capsule_kernel(np.ascontiguousarray(o, np.float64), np.ascontiguousarray(d, np.float64),
                        np.ascontiguousarray(cap.a, np.float64), np.ascontiguousarray(cap.b, np.float64),
                        float(cap.radius), out)
    return out


@dataclass
class RgbdCamera:
    config: CameraConfig = field(default_factory=CameraConfig)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __post_init__(self) -> None:
        cfg = self.config
        self.T_world_cam = look_at(np.array(cfg.position), np.array(cfg.look_at))
        self._grid = np.mgrid[0:self.config.height, 0:self.config.width]
        self._pool: np.ndarray | None = None
        self._pose = None  # what the pose's caches below were made from (_posed makes them anew on a new pose)
        self._posed()
        # compile (or load) the ray-capsule kernel now, not in a frame of a real-time loop
        _ray_capsule(np.zeros(3), np.array([[0.0, 0.0, 1.0]]), Capsule(np.zeros(3), np.ones(3), 0.1))

    def _posed(self) -> None:
        """Drop what was derived from an earlier pose when T_world_cam has been replaced: the rays, the
        pose's inverse and the static scene."""
        if self._pose is not self.T_world_cam:
            self._pose = self.T_world_cam
            self._rays: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            self._T_cam_world = np.linalg.inv(self.T_world_cam)
            self._static: tuple[np.ndarray, np.ndarray] | None = None

    def rays(self, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Unit ray directions (H, W, s*s, 3) in the world, and the camera centre (3,)."""
        self._posed()
        if supersample not in self._rays:
            cfg, k = self.config, supersample
            offs = (np.arange(k) + 0.5) / k - 0.5
            v, u = np.mgrid[0:cfg.height, 0:cfg.width].astype(float)
            uu = u[..., None, None] + offs[None, None, :, None]
            vv = v[..., None, None] + offs[None, None, None, :]
            uu, vv = np.broadcast_arrays(uu, vv)
            d = np.stack([(uu - cfg.width / 2) / cfg.f_px, (vv - cfg.height / 2) / cfg.f_px, np.ones_like(uu)], -1)
            d = d.reshape(cfg.height, cfg.width, k * k, 3) @ self.T_world_cam[:3, :3].T
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            self._rays[supersample] = (d, self.T_world_cam[:3, 3].copy())
        return self._rays[supersample]

    def project(self, p_world: np.ndarray) -> np.ndarray:
        """Pixel (u, v) and depth Z (m) of world points (..., 3) -> (..., 3)."""
        self._posed()
        T = self._T_cam_world
        pc = np.asarray(p_world, float) @ T[:3, :3].T + T[:3, 3]
        K = self.config.K
        return np.stack([K[0, 0] * pc[..., 0] / pc[..., 2] + K[0, 2], K[1, 1] * pc[..., 1] / pc[..., 2] + K[1, 2],
                         pc[..., 2]], -1)

    def render_static(self, markers: bool = False, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(colour (H, W, 3) float, depth along the optical axis (H, W)) of the scene without the ball."""
        d, o = self.rays(supersample)
        colour = np.broadcast_to(WALL_RGB, d.shape).copy()
        dist = np.full(d.shape[:-1], 8.0)  # the walls, far away

        def plane_hit(normal_axis: int, value: float) -> np.ndarray:
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (value - o[normal_axis]) / d[..., normal_axis]
            return np.where(s > 0, s, np.inf)

        s_floor = plane_hit(2, C.FLOOR_Z)
        floor = s_floor < dist
        colour[floor], dist[floor] = FLOOR_RGB, s_floor[floor]
        s_tab = plane_hit(2, 0.0)
        q = o + s_tab[..., None] * d
        table = (s_tab < dist) & (np.abs(q[..., 0]) <= C.HALF_WIDTH) & (np.abs(q[..., 1]) <= C.HALF_LENGTH)
        ax, ay = np.abs(q[..., 0]), np.abs(q[..., 1])
        lines = table & ((ax >= C.HALF_WIDTH - EDGE_LINE) | (ay >= C.HALF_LENGTH - EDGE_LINE) | (ax <= CENTRE_LINE / 2))
        colour[table] = TABLE_RGB
        colour[lines] = LINE_RGB
        dist[table] = s_tab[table]
        if markers:
            for mid, (cx, cy) in M.MARKERS.items():
                lx = (q[..., 0] - cx) / M.MARKER_SIZE + 0.5  # 0..1 across the black square
                ly = (cy - q[..., 1]) / M.MARKER_SIZE + 0.5  # image rows run towards -y
                margin = M.QUIET / M.MARKER_SIZE
                inside = table & (lx >= -margin) & (lx < 1 + margin) & (ly >= -margin) & (ly < 1 + margin)
                colour[inside] = 255.0
                cells = table & (lx >= 0) & (lx < 1) & (ly >= 0) & (ly < 1)
                bitmap = M.marker_bitmap(mid)
                ci = np.clip((ly[cells] * M.CELLS).astype(int), 0, M.CELLS - 1)
                cj = np.clip((lx[cells] * M.CELLS).astype(int), 0, M.CELLS - 1)
                colour[cells] = bitmap[ci, cj][:, None] * 255.0
        s_net = plane_hit(1, 0.0)
        qn = o + s_net[..., None] * d
        net = ((s_net < dist) & (np.abs(qn[..., 0]) <= C.NET_HALF_LENGTH)
               & (qn[..., 2] >= 0) & (qn[..., 2] <= C.NET_HEIGHT))
        colour[net] = 0.5 * colour[net] + 0.5 * NET_RGB  # a mesh: half see-through
        dist[net] = s_net[net]
        forward = self.T_world_cam[:3, 2]
        depth = dist * (d @ forward)
        return colour.mean(axis=2), depth.mean(axis=2)

    def _window(self, centre: np.ndarray, radius: float) -> tuple[slice, slice] | None:
        """The pixel window (rows, cols) that a sphere (centre (3,) m, radius m) can cover; None when it is
        wholly outside the image, the whole image when it reaches behind the camera."""
        cfg = self.config
        u, v, z = self.project(centre)
        if z - radius <= 0.05:
            return slice(0, cfg.height), slice(0, cfg.width)
        r = cfg.f_px * radius / (z - radius) + 2
        u0, u1 = int(max(0, np.floor(u - r))), int(min(cfg.width, np.ceil(u + r) + 1))
        v0, v1 = int(max(0, np.floor(v - r))), int(min(cfg.height, np.ceil(v + r) + 1))
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)

    def _objects(self, colour: np.ndarray, depth: np.ndarray, objects) -> None:
        """Draw discs and capsules over the scene, in place, where they are nearer than it. Each object's
        rays are cast only over the window its bounding sphere can cover."""
        rays, o = self.rays(1)
        forward = self.T_world_cam[:3, 2]
        for obj in objects:
            if isinstance(obj, Disc):
                centre, bound = np.asarray(obj.centre, float), obj.radius
            else:
                a, b = np.asarray(obj.a, float), np.asarray(obj.b, float)
                centre, bound = 0.5 * (a + b), 0.5 * float(np.linalg.norm(b - a)) + obj.radius
            win = self._window(centre, bound)
            if win is None:
                continue
            d = rays[win[0], win[1], 0, :]
            shape = d.shape[:2]
            d = d.reshape(-1, 3)
            if isinstance(obj, Disc):
                n = np.asarray(obj.normal, float)
                with np.errstate(divide="ignore", invalid="ignore"):
                    s = ((centre - o) @ n) / (d @ n)
                q = o + np.where(np.isfinite(s), s, 0.0)[:, None] * d - centre
                dist = np.where((s > 0) & (np.einsum("ij,ij->i", q, q) <= obj.radius**2), s, np.inf)
            else:
                dist = _ray_capsule(o, d, obj)
            z = (dist * (d @ forward)).reshape(shape)
            zwin, cwin = depth[win], colour[win]
            near = z < zwin
            cwin[near] = obj.rgb
            zwin[near] = z[near]

    def _noise(self, shape: tuple[int, ...], rng: np.random.Generator | None = None) -> np.ndarray:
        """Unit Gaussian noise of `shape` (float32): a random window of a pool drawn once, so a frame
        costs a slice rather than a million fresh draws (the pool holds four frames' worth). The pool
        comes from the camera's own generator; the window from `rng` when given."""
        size = int(np.prod(shape))
        if self._pool is None or self._pool.size < 2 * size:
            self._pool = self.rng.standard_normal(4 * size + 4 * 3 * self.config.width * self.config.height,
                                                  dtype=np.float32)
        off = int((rng if rng is not None else self.rng).integers(0, self._pool.size - size))
        return self._pool[off:off + size].reshape(shape)

    def render(self, ball_positions: np.ndarray | None, static: tuple[np.ndarray, np.ndarray] | None = None,
               noise: bool = True, objects=(), rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8, depth float32 m) with the ball at the sub-exposure positions (k, 3) averaged, and
        the paddle and arm (`objects`: Disc and Capsule, world frame) when present."""
        colour, depth = static if static is not None else self.render_static()
        colour = np.array(colour, dtype=np.float32)
        depth = np.array(depth, dtype=np.float32)
        if objects:
            self._objects(colour, depth, objects)
        cfg = self.config
        if ball_positions is not None and len(ball_positions):
            pts = np.atleast_2d(ball_positions)
            k = len(pts)
            proj = self.project(pts)
            front = proj[:, 2] > 0.05
            if front.any():
                r_max = cfg.f_px * C.BALL_RADIUS / proj[front, 2].min()
                u0 = int(max(0, proj[front, 0].min() - r_max - 2))
                u1 = int(min(cfg.width, proj[front, 0].max() + r_max + 3))
                v0 = int(max(0, proj[front, 1].min() - r_max - 2))
                v1 = int(min(cfg.height, proj[front, 1].max() + r_max + 3))
            if front.any() and u0 < u1 and v0 < v1:
                sl = (slice(v0, v1), slice(u0, u1))
                vv, uu = self._grid[0][sl], self._grid[1][sl]
                zwin = depth[sl]
                cover = np.zeros(zwin.shape)
                zsum = np.zeros(zwin.shape)
                for (pu, pv, z) in proj[front]:
                    r = cfg.f_px * C.BALL_RADIUS / z
                    rho = np.hypot(uu - pu, vv - pv)
                    c = np.clip(0.5 - (rho - r), 0.0, 1.0)
                    c = np.where(z < zwin, c, 0.0)  # hidden behind something nearer
                    # depth of the sphere's visible surface: Z_c - R sqrt(1 - (rho / r)^2)
                    z_surf = z - C.BALL_RADIUS * np.sqrt(np.clip(1.0 - (rho / r) ** 2, 0.0, 1.0))
                    cover += c
                    zsum += c * z_surf
                cover /= k
                cwin = colour[sl]
                cwin += (cover[..., None] * (BALL_RGB - cwin)).astype(np.float32)
                seen = cover > 0.5
                zwin[seen] = zsum[seen] / (cover[seen] * k)
        if noise:
            colour += cfg.colour_noise * self._noise(colour.shape, rng)
            sigma = cfg.depth_noise_m + cfg.depth_noise_per_m2 * depth * depth
            depth += self._noise(depth.shape, rng) * sigma
        np.clip(colour, 0, 255, out=colour)
        return colour.astype(np.uint8), depth

    def capture(self, t_exposure: float, ball_at, sub_samples: int = 5, objects=()) -> Frame | None:
        """The frame exposed around t_exposure (s), or None when it is dropped. ball_at(t) -> (3,) m
        or None (no ball). The ball is sampled at `sub_samples` instants across the exposure; the
        paddle and arm (`objects`) are drawn where they are at t_exposure."""
        cfg = self.config
        if self.rng.random() < cfg.drop_probability:
            return None
        bgr, depth = self.expose(t_exposure, ball_at, sub_samples, objects)
        return Frame(bgr, depth, t_exposure, t_exposure + cfg.latency_s)

    def expose(self, t_exposure: float, ball_at, sub_samples: int = 5, objects=(),
               rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(bgr uint8, depth float32) of the exposure centred at t_exposure (never dropped); the noise's
        draws from `rng` when given, else from the camera's own generator."""
        cfg = self.config
        self._posed()
        if self._static is None:
            colour, depth = self.render_static()
            self._static = (colour.astype(np.float32), depth.astype(np.float32))
        ts = t_exposure + cfg.exposure_s * (np.arange(sub_samples) + 0.5 - sub_samples / 2) / sub_samples
        pts = [ball_at(t) for t in ts]
        balls = np.array([p for p in pts if p is not None]) if any(p is not None for p in pts) else None
        rgb, depth = self.render(balls, static=self._static, objects=objects, rng=rng)
        import cv2  # the channel swap to BGR, as a RealSense colour stream arrives (10x a NumPy strided copy)

        return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), depth


def calibrated_camera(camera: RgbdCamera):
    """The camera's intrinsics and its pose from the ArUco board, as the controller will know them:
    (Intrinsics, T_world_cam (4, 4), reprojection rms px). The pose is measured on a rendered image of
    the board by the perception pipeline's own calibration, never copied from the simulator."""
    from spikepingpong.perception.calibration import Intrinsics, calibrate_extrinsics

    intr = Intrinsics(camera.config.K, np.zeros(5), camera.config.width, camera.config.height)
    board, _ = camera.render(None, static=camera.render_static(markers=True, supersample=3))
    ext = calibrate_extrinsics(board[..., ::-1].copy(), intr)
    return intr, ext.T_world_cam, ext.rms_px
