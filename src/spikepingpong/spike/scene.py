"""The contact scene a spike camera sees: the paddle (blade and handle), the ball, a wall behind.

Analytic ray casting with edge coverage (anti-aliasing) gives the colour radiance (H, W, 3) at any instant,
so the sensor can integrate it at sub-frame times. The ball flies straight at constant velocity into
the face, where the physics' racket model turns it; over a few milliseconds gravity moves it < 0.1 mm.

Colours are the paper's (DESIGN §6): the paddle's rubber RGB (65, 31, 31), the ball RGB (79, 58, 34);
the wall and the wooden handle are ours. Radiance = colour / 255 (1.0 fills a threshold every tick).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.physics import DEFAULT, PaddleState, PhysicsParams, racket_contact

PADDLE_RGB = (65, 31, 31)
BALL_RGB = (79, 58, 34)
HANDLE_RGB = (150, 112, 64)
WALL_RGB = (172, 176, 182)
HANDLE_LENGTH = 0.10  # m
HANDLE_WIDTH = 0.026  # m


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera: f (px), principal point (cx, cy) px, image (height, width), pose T_world_cam.

    Camera frame: x right, y down, z forward (OpenCV)."""

    f: float
    cx: float
    cy: float
    height: int
    width: int
    T_world_cam: np.ndarray

    def rays(self, supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """(origin (3,), directions (H, W, s*s, 3)) in the world frame, through sub-pixel centres."""
        k = supersample
        offs = (np.arange(k) + 0.5) / k - 0.5
        u = np.arange(self.width)[None, :, None, None] + offs[None, None, :, None]
        v = np.arange(self.height)[:, None, None, None] + offs[None, None, None, :]
        u, v = np.broadcast_arrays(u, v)
        d = np.stack([(u - self.cx) / self.f, (v - self.cy) / self.f, np.ones_like(u, dtype=float)], -1)
        d = d.reshape(self.height, self.width, k * k, 3)
        R = self.T_world_cam[:3, :3]
        return self.T_world_cam[:3, 3], d @ R.T

    def project(self, p_world: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of world points (..., 3)."""
        T = np.linalg.inv(self.T_world_cam)
        pc = np.asarray(p_world) @ T[:3, :3].T + T[:3, 3]
        return np.stack([self.f * pc[..., 0] / pc[..., 2] + self.cx, self.f * pc[..., 1] / pc[..., 2] + self.cy], -1)


def roi_camera(cam: PinholeCamera, point_world: np.ndarray, size: int) -> tuple[PinholeCamera, tuple[int, int]]:
    """The size x size region of interest of `cam` centred on where `point_world` images, and its
    top-left pixel (u0, v0) on the full sensor (clamped inside it): the same pinhole, shifted."""
    u, v = cam.project(np.asarray(point_world, float))
    u0 = int(np.clip(round(u - size / 2), 0, cam.width - size))
    v0 = int(np.clip(round(v - size / 2), 0, cam.height - size))
    return PinholeCamera(cam.f, cam.cx - u0, cam.cy - v0, size, size, cam.T_world_cam), (u0, v0)


@dataclass(frozen=True)
class Contact:
    """One ball meeting a static-or-moving paddle: the truth the measurement is judged against.

    t_contact s; p_contact: ball centre at contact (3,) m; v_in / v_out (3,) m/s; offset_mm (2,) the
    physics' contact offset in paddle coordinates (x right, y up as seen looking at the face)."""

    centre: np.ndarray
    rotation: np.ndarray
    paddle_velocity: np.ndarray
    t_contact: float
    p_contact: np.ndarray
    v_in: np.ndarray
    v_out: np.ndarray
    offset_mm: np.ndarray

    def ball_at(self, t: float) -> np.ndarray:
        dt = t - self.t_contact
        return self.p_contact + (self.v_in if dt < 0 else self.v_out) * dt

    def paddle_centre_at(self, t: float) -> np.ndarray:
        return self.centre + self.paddle_velocity * (t - self.t_contact)


def make_contact(centre: np.ndarray, rotation: np.ndarray, offset_mm: np.ndarray, v_in: np.ndarray,
                 paddle_velocity: np.ndarray | None = None, t_contact: float = 0.0,
                 params: PhysicsParams = DEFAULT) -> Contact:
    """A contact at `offset_mm` on the face, with the outgoing ball from the physics' racket model."""
    R = np.asarray(rotation, float)
    vp = np.zeros(3) if paddle_velocity is None else np.asarray(paddle_velocity, float)
    n = R[:, 2]
    p_c = np.asarray(centre, float) + R[:, :2] @ (np.asarray(offset_mm, float) / 1000.0) + params.ball_radius * n
    res = racket_contact(p_c[None], np.asarray(v_in, float)[None], np.zeros((1, 3)),
                         PaddleState(np.asarray(centre, float)[None], R[None], vp[None], np.zeros((1, 3))), params)
    if not res.hit[0]:
        raise ValueError("the ball does not meet the face (outside the blade, or moving away from it)")
    return Contact(np.asarray(centre, float), R, vp, t_contact, p_c, np.asarray(v_in, float), res.v[0],
                   res.offset_mm[0])


class Renderer:
    """Renders one camera's view again and again, one ray per pixel with analytic edge coverage.

    Each pixel's ray meets the paddle's plane exactly (perspective); the blade's and the handle's
    coverage come from the signed distance to their edges in that plane, converted to pixels. The
    ball is the projected disc of the sphere (centre f X/Z, radius f r/Z; off-axis stretching is
    under 1 % of the radius in a region of interest), with coverage from the distance to its rim.
    Layers are composited front to back: ball over blade and handle over the wall.
    """

    def __init__(self, cam: PinholeCamera):
        self.cam = cam
        o, d = cam.rays(1)
        self.o = o
        self.d = np.ascontiguousarray(d.reshape(cam.height, cam.width, 3), dtype=float)
        self._T_cam_world = np.linalg.inv(cam.T_world_cam)
        self._ray_norm = np.ascontiguousarray(np.linalg.norm(self.d, axis=-1))

    def radiance(self, contact: Contact, t: float, out: np.ndarray | None = None, boxed: bool = True) -> np.ndarray:
        """Colour radiance (H, W, 3) in [0, 1] at time t (written into `out` if given). `boxed`: the formula only
        within the boxes the paddle and the ball can cover, the wall elsewhere (`_boxes`; the same values as
        boxed=False, which evaluates it at every pixel)."""
        c = contact.paddle_centre_at(t)
        bc = self._T_cam_world[:3, :3] @ contact.ball_at(t) + self._T_cam_world[:3, 3]
        if bc[2] > 0:
            ball = np.array([self.cam.f * bc[0] / bc[2] + self.cam.cx, self.cam.f * bc[1] / bc[2] + self.cam.cy,
                             self.cam.f * C.BALL_RADIUS / bc[2]])
        else:  # behind the camera: not in the picture
            ball = np.array([0.0, 0.0, -np.inf])
        shape = (self.cam.height, self.cam.width, 3)
        if out is None:
            out = np.empty(shape)
        elif out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out: expected a C-contiguous float64 array {shape}, got {out.dtype} {out.shape}")
        R = np.ascontiguousarray(contact.rotation, dtype=float)
        c = np.asarray(c, float)
        box = self._boxes(c, R, ball) if boxed else _full_box(self.cam.height, self.cam.width)
        _radiance_kernel(self.d, np.asarray(self.o, float), c, R, self._ray_norm, float(self.cam.f), ball, _COLOURS,
                         box, out)
        return out

    def _boxes(self, c: np.ndarray, R: np.ndarray, ball: np.ndarray) -> np.ndarray:
        """The pixel boxes outside which the blade's, the handle's and the ball's coverage is exactly zero:
        rows (blade, handle, ball) of [i0, i1, j0, j1], rows i0:i1 and columns j0:j1 (int64 (3, 4); the whole
        image where in doubt, nothing for a ball out of the picture). `_boxes_kernel` has the argument."""
        cam = self.cam
        out = np.empty((3, 4), np.int64)
        _boxes_kernel(np.asarray(c, float), np.asarray(R, float), np.asarray(self.o, float), self._T_cam_world,
                      float(cam.f), float(cam.cx), float(cam.cy), int(cam.height), int(cam.width),
                      np.asarray(ball, float), out)
        return out


# wall, blade, handle, ball: the layers' colours as radiance
_COLOURS = np.array([WALL_RGB, PADDLE_RGB, HANDLE_RGB, BALL_RGB], float) / 255.0
# the blade's square and the handle's strip in the paddle's plane: x0, x1, y0, y1 (m), as the kernel draws them
_SHAPES = np.array([[-C.PADDLE_RADIUS, C.PADDLE_RADIUS, -C.PADDLE_RADIUS, C.PADDLE_RADIUS],
                    [-HANDLE_WIDTH / 2, HANDLE_WIDTH / 2, 0.9 * C.PADDLE_RADIUS, C.PADDLE_RADIUS + HANDLE_LENGTH]])


def _full_box(h: int, w: int) -> np.ndarray:
    """Every box the whole image (see `Renderer._boxes`)."""
    return np.array([[0, h, 0, w]] * 3, np.int64)


@njit(cache=True, inline="always")
def _span(lo_value, hi_value, n):
    """[lo, hi): the pixel indices within a pixel of the values lo_value..hi_value, clipped to 0..n."""
    lo = min(max(np.floor(lo_value) - 1.0, 0.0), float(n))
    hi = min(max(np.ceil(hi_value) + 2.0, lo), float(n))
    return int(lo), int(hi)


@njit(cache=True)
def _boxes_kernel(c, R, o, T_cam_world, f, cx, cy, H, W, ball, out):
    """`Renderer._boxes`. The blade lies in its square, the handle in its strip (`_SHAPES`, in the paddle's
    plane through c, axes R's columns). A plane point q at distance e from a shape's rectangle is at least e
    from the blade (which lies in its square) and at least e / sqrt(2) from the handle's strip in the
    kernel's max-of-gaps distance, and at most D + e from the camera (D: the rectangle's farthest corner).
    The kernel turns metres into pixels by f / (that distance), so q's coverage is zero (signed distance
    >= 0.5 px) once e (f - 1) >= D: outside the rectangle grown by m = D / (f - 1). The grown rectangle,
    wholly in front of the camera, images inside the convex hull of its corners' pixels (a ray that meets
    the plane behind the camera, or nearly parallel to it, meets it outside); its box, a pixel wider each
    way for rounding, bounds the shape's pixels. The ball: a pixel farther than its radius + 1.5 px from
    the disc's centre along u or v is more than 1 px outside its rim. Outside every box the kernel's
    formula gives the wall's colour exactly (0 x a colour difference added to it), which it writes there."""
    gap = abs((c[0] - o[0]) * R[0, 2] + (c[1] - o[1]) * R[1, 2] + (c[2] - o[2]) * R[2, 2])
    for k in range(2):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = 0, H, 0, W
        x0, x1, y0, y1 = _SHAPES[k, 0], _SHAPES[k, 1], _SHAPES[k, 2], _SHAPES[k, 3]
        far = 0.0
        for x in (x0, x1):
            for y in (y0, y1):
                d2 = 0.0
                for a in range(3):
                    e = c[a] + x * R[a, 0] + y * R[a, 1] - o[a]
                    d2 += e * e
                far = max(far, np.sqrt(d2))
        if not (f > 2.0 and np.isfinite(far) and gap > 1e-6):
            continue
        m = far / (f - 1.0) + 1e-6
        ok = True
        u_lo, u_hi, v_lo, v_hi = np.inf, -np.inf, np.inf, -np.inf
        for x in (x0 - m, x1 + m):
            for y in (y0 - m, y1 + m):
                pc = np.empty(3)
                for a in range(3):
                    pc[a] = T_cam_world[a, 3]
                    for b in range(3):
                        pc[a] += T_cam_world[a, b] * (c[b] + x * R[b, 0] + y * R[b, 1])
                if not (np.isfinite(pc[0]) and np.isfinite(pc[1]) and pc[2] > 1e-6):
                    ok = False
                    break
                u = f * pc[0] / pc[2] + cx
                v = f * pc[1] / pc[2] + cy
                u_lo, u_hi, v_lo, v_hi = min(u_lo, u), max(u_hi, u), min(v_lo, v), max(v_hi, v)
            if not ok:
                break
        if ok:
            out[k, 0], out[k, 1] = _span(v_lo, v_hi, H)
            out[k, 2], out[k, 3] = _span(u_lo, u_hi, W)
    if ball[2] == -np.inf:  # no ball in the picture
        out[2, 0], out[2, 1], out[2, 2], out[2, 3] = 0, 0, 0, 0
    elif np.isfinite(ball[0]) and np.isfinite(ball[1]) and np.isfinite(ball[2]):
        reach = ball[2] + 1.5
        out[2, 0], out[2, 1] = _span(ball[1] - reach, ball[1] + reach, H)
        out[2, 2], out[2, 3] = _span(ball[0] - reach, ball[0] + reach, W)
    else:
        out[2, 0], out[2, 1], out[2, 2], out[2, 3] = 0, H, 0, W


@njit(cache=True, inline="always")
def _coverage(signed_px):
    """The share of a pixel inside an edge at signed distance signed_px (px, negative inside)."""
    return min(max(0.5 - signed_px, 0.0), 1.0)


@njit(cache=True, error_model="numpy")  # numpy's rules for / 0 (inf, NaN), as the array formulation had
def _radiance_kernel(d, o, c, R, ray_norm, f, ball, colours, box, out):
    """Renderer.radiance, pixel by pixel: the ray (H, W, 3) meets the paddle's plane (centre c, axes the
    columns of R) where its blade's and handle's coverage are measured in the plane, converted to pixels
    (metres per pixel where the ray meets the plane: its length / f; the obliquity of the near-frontal
    views used here stretches the footprint by < 4 %, which only softens the anti-aliased edge); the
    ball (u, v, radius px) is the projected disc, over both. Only pixels inside the blade's, the handle's or
    the ball's box (int64 (3, 4), `Renderer._boxes`) are computed; the others are the wall."""
    H, W = ray_norm.shape
    nx, ny, nz = R[0, 2], R[1, 2], R[2, 2]
    ocx, ocy, ocz = o[0] - c[0], o[1] - c[1], o[2] - c[2]
    num = -(ocx * nx + ocy * ny + ocz * nz)  # (c - o) . n
    base_x = ocx * R[0, 0] + ocy * R[1, 0] + ocz * R[2, 0]  # (o - c) . R_x
    base_y = ocx * R[0, 1] + ocy * R[1, 1] + ocz * R[2, 1]
    pr = C.PADDLE_RADIUS
    for i in range(H):
        in0, in1, in2 = box[0, 0] <= i < box[0, 1], box[1, 0] <= i < box[1, 1], box[2, 0] <= i < box[2, 1]
        for j in range(W):
            if not ((in0 and box[0, 2] <= j < box[0, 3]) or (in1 and box[1, 2] <= j < box[1, 3])
                    or (in2 and box[2, 2] <= j < box[2, 3])):
                for k in range(3):
                    out[i, j, k] = colours[0, k]
                continue
            dx, dy, dz = d[i, j, 0], d[i, j, 1], d[i, j, 2]
            dn = dx * nx + dy * ny + dz * nz
            s = num / (dn if abs(dn) > 1e-12 else 1e-12)
            qx = s * (dx * R[0, 0] + dy * R[1, 0] + dz * R[2, 0]) + base_x
            qy = s * (dx * R[0, 1] + dy * R[1, 1] + dz * R[2, 1]) + base_y
            px_per_m = f / (abs(s) * ray_norm[i, j])
            # (sqrt, not hypot: these lengths are centimetres and pixels, far from overflow, and hypot's
            # guard is most of a pixel's cost)
            blade = _coverage((np.sqrt(qx * qx + qy * qy) - pr) * px_per_m)
            hx = (abs(qx) - HANDLE_WIDTH / 2) * px_per_m
            hy_lo = (pr * 0.9 - qy) * px_per_m
            hy_hi = (qy - (pr + HANDLE_LENGTH)) * px_per_m
            handle = _coverage(max(max(hx, hy_lo), hy_hi)) * (1.0 - blade)
            bu, bv = j - ball[0], i - ball[1]
            cov = _coverage(np.sqrt(bu * bu + bv * bv) - ball[2])
            for k in range(3):
                wall = colours[0, k]
                v = wall + blade * (colours[1, k] - wall) + handle * (colours[2, k] - wall)
                out[i, j, k] = v + cov * (colours[3, k] - v)


def render(cam: PinholeCamera, contact: Contact, t: float) -> np.ndarray:
    """Colour radiance (H, W, 3) in [0, 1] of the scene at time t (see Renderer for many frames)."""
    return Renderer(cam).radiance(contact, t)
