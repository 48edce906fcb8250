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
        self.d = d.reshape(cam.height, cam.width, 3)
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        self.u, self.v = u.astype(float), v.astype(float)
        self._T_cam_world = np.linalg.inv(cam.T_world_cam)
        self._ray_norm = np.linalg.norm(self.d, axis=-1)

    @staticmethod
    def _coverage(signed_px: np.ndarray) -> np.ndarray:
        return np.clip(0.5 - signed_px, 0.0, 1.0)

    def radiance(self, contact: Contact, t: float) -> np.ndarray:
        """Colour radiance (H, W, 3) in [0, 1] at time t."""
        d, o = self.d, self.o
        c = contact.paddle_centre_at(t)
        R = contact.rotation
        n = R[:, 2]
        dn = d @ n
        s = ((c - o) @ n) / np.where(np.abs(dn) > 1e-12, dn, 1e-12)
        qx = s * (d @ R[:, 0]) + (o - c) @ R[:, 0]
        qy = s * (d @ R[:, 1]) + (o - c) @ R[:, 1]
        # metres per pixel where the ray meets the plane: its length / f (the obliquity of the near-frontal
        # views used here stretches the footprint by < 4 %, which only softens the anti-aliased edge)
        m_per_px = np.abs(s) * self._ray_norm / self.cam.f
        blade = self._coverage((np.hypot(qx, qy) - C.PADDLE_RADIUS) / m_per_px)
        hx = (np.abs(qx) - HANDLE_WIDTH / 2) / m_per_px
        hy_lo = (C.PADDLE_RADIUS * 0.9 - qy) / m_per_px
        hy_hi = (qy - (C.PADDLE_RADIUS + HANDLE_LENGTH)) / m_per_px
        handle = self._coverage(np.maximum(np.maximum(hx, hy_lo), hy_hi)) * (1.0 - blade)
        bc = self._T_cam_world[:3, :3] @ contact.ball_at(t) + self._T_cam_world[:3, 3]
        bu, bv = self.cam.f * bc[0] / bc[2] + self.cam.cx, self.cam.f * bc[1] / bc[2] + self.cam.cy
        br = self.cam.f * C.BALL_RADIUS / bc[2]
        ball = self._coverage(np.hypot(self.u - bu, self.v - bv) - br)
        wall = np.array(WALL_RGB) / 255.0
        out = wall + blade[..., None] * (np.array(PADDLE_RGB) / 255.0 - wall)
        out += handle[..., None] * (np.array(HANDLE_RGB) / 255.0 - wall)
        out += ball[..., None] * (np.array(BALL_RGB) / 255.0 - out)
        return out


def render(cam: PinholeCamera, contact: Contact, t: float) -> np.ndarray:
    """Colour radiance (H, W, 3) in [0, 1] of the scene at time t (see Renderer for many frames)."""
    return Renderer(cam).radiance(contact, t)
