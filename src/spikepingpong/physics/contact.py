"""Impacts: the table bounce and the racket contact. Arrays are (N, 3), world frame, SI units.

Both use the same impulse model of a hollow ball (thin shell, I = 2/3 m r^2) meeting a surface of
normal n at the contact point -r n from the centre. The slip of the contact point is
u = v_t - r (w x n) (relative to the surface). A tangential impulse of alpha m |u| against u changes
the ball by dv_t = -alpha u and dw = (3 alpha / 2r) (n x u). After it the slip is u (1 - 5 alpha / 2):
alpha = 2/5 is rolling, alpha < 2/5 sliding (Nakashima et al. 2010, hollow-ball values: 3/(2r) and
2/5; the solid-ball 5/(2r) and 2/7 are wrong here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.physics.params import PhysicsParams

# From the ball's moment of inertia I = k m r^2 (k = 2/3, a thin shell): a tangential impulse alpha m |u|
# changes the spin by (alpha / (k r)) (n x u), and the contact point stops slipping (rolls) at
# alpha = k / (1 + k). For the shell these are 3 / (2r) and 2/5 (Nakashima et al. 2010).
SPIN_GAIN = 1.0 / C.BALL_INERTIA_FACTOR  # 3/2: dw = SPIN_GAIN * alpha / r * (n x u)
ROLLING_ALPHA = C.BALL_INERTIA_FACTOR / (1.0 + C.BALL_INERTIA_FACTOR)  # 2/5


def _tangential_impulse(
    v_t: np.ndarray, w: np.ndarray, n: np.ndarray, alpha: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Apply dv_t = -alpha u, dw = (3 alpha / 2r) (n x u) with u = v_t - r (w x n). Shapes (N, 3), alpha (N,)."""
    u = v_t - r * np.cross(w, n)
    a = alpha[:, None]
    return v_t - a * u, w + (SPIN_GAIN / r) * a * np.cross(n, u)


def table_bounce(v: np.ndarray, w: np.ndarray, params: PhysicsParams) -> tuple[np.ndarray, np.ndarray]:
    """Outgoing (v, w) of balls meeting the table (normal +z) with incoming v (N, 3) m/s, w (N, 3) rad/s.

    Nakashima et al. 2010: v_n' = -e v_n; alpha = min(2/5, mu (1 + e) |v_n| / |u|) chooses the
    sliding (Coulomb) or rolling regime; then the tangential impulse above. The restitution may fall
    with the impact speed, e = e0 - e1 |v_n| (clipped to [0, 1]); e1 = 0 is the constant law.
    """
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    mu, r = params.table_friction, params.ball_radius
    v_n = v[:, 2]
    e = np.clip(params.table_restitution - params.table_restitution_slope * np.abs(v_n), 0.0, 1.0)
    # n = +z: w x n = (w_y, -w_x, 0) and n x u = (-u_y, u_x, 0), written out (np.cross is slow)
    ux = v[:, 0] - r * w[:, 1]
    uy = v[:, 1] + r * w[:, 0]
    slip = np.hypot(ux, uy)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.where(slip > 0, np.minimum(ROLLING_ALPHA, mu * (1 + e) * np.abs(v_n) / slip), 0.0)
    v_out = np.empty_like(v)
    v_out[:, 0] = v[:, 0] - alpha * ux
    v_out[:, 1] = v[:, 1] - alpha * uy
    v_out[:, 2] = -e * v_n
    k = SPIN_GAIN * alpha / r
    w_out = w.copy()
    w_out[:, 0] -= k * uy
    w_out[:, 1] += k * ux
    return v_out, w_out


@njit(cache=True)
def _paddle_check(R, centre, velocity, omega):
    """0 where the paddles are valid; 1: a rotation is not proper (R^T R within numpy's allclose of the
    identity, atol 1e-6 and rtol 1e-5, and det > 0; NaN fails it); 2, 4, 5: centre, velocity or omega
    is not finite (3, the rotation's, is caught by the first test)."""
    for n in range(R.shape[0]):
        for i in range(3):
            for k in range(3):
                g = R[n, 0, i] * R[n, 0, k] + R[n, 1, i] * R[n, 1, k] + R[n, 2, i] * R[n, 2, k]
                eye = 1.0 if i == k else 0.0
                if not abs(g - eye) <= 1e-6 + 1e-5 * eye:
                    return 1
        det = (R[n, 0, 0] * (R[n, 1, 1] * R[n, 2, 2] - R[n, 1, 2] * R[n, 2, 1])
               - R[n, 0, 1] * (R[n, 1, 0] * R[n, 2, 2] - R[n, 1, 2] * R[n, 2, 0])
               + R[n, 0, 2] * (R[n, 1, 0] * R[n, 2, 1] - R[n, 1, 1] * R[n, 2, 0]))
        if not det > 0:
            return 1
    if not _all_finite(centre):
        return 2
    if not _all_finite(velocity):
        return 4
    if not _all_finite(omega):
        return 5
    return 0


@njit(cache=True, inline="always")
def _all_finite(a):
    for x in a:
        if not np.isfinite(x):
            return False
    return True


@dataclass(frozen=True)
class PaddleState:
    """Paddles, one per ball or one broadcast to all, in the world frame.

    centre: (N, 3) m, the face centre; rotation: (N, 3, 3), R_world_paddle whose columns are the
    paddle's x and y axes (right and up as seen looking at the face) and z (the face normal, out of
    the face towards the ball it will hit); velocity:
    (N, 3) m/s of the centre; omega: (N, 3) rad/s.
    """

    centre: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    omega: np.ndarray

    def __post_init__(self) -> None:
        R = np.asarray(self.rotation, float)
        if R.ndim != 3 or R.shape[1:] != (3, 3):
            raise ValueError(f"PaddleState.rotation: expected shape (N, 3, 3), got {R.shape}")
        # one compiled pass (the simulator builds a paddle every millisecond of a swing)
        bad = _paddle_check(np.ascontiguousarray(R), *(np.asarray(getattr(self, name), float).reshape(-1)
                                                       for name in ("centre", "velocity", "omega")))
        if bad == 1:
            raise ValueError("PaddleState.rotation: expected proper rotations (orthonormal, det +1)")
        if bad:
            name = ("centre", "rotation", "velocity", "omega")[bad - 2]
            raise ValueError(f"PaddleState.{name}: expected finite values, got NaN or inf")

    @staticmethod
    def static(centre: np.ndarray, rotation: np.ndarray) -> PaddleState:
        centre = np.atleast_2d(np.asarray(centre, dtype=float))
        rotation = np.asarray(rotation, dtype=float).reshape(-1, 3, 3)
        zero = np.zeros_like(centre)
        return PaddleState(centre, rotation, zero, zero)

    @property
    def normal(self) -> np.ndarray:
        """(N, 3): the face normal, the paddle's z axis in the world."""
        return self.rotation[..., :, 2]

    def take(self, index: np.ndarray) -> PaddleState:
        """The paddles of the balls `index` (a broadcast single paddle stays single)."""
        def pick(a: np.ndarray) -> np.ndarray:
            return a if a.shape[0] == 1 else a[index]
        return PaddleState(pick(self.centre), pick(self.rotation), pick(self.velocity), pick(self.omega))


@dataclass(frozen=True)
class RacketResult:
    """What a racket contact did. hit: (N,) bool; v, w: (N, 3) outgoing (unchanged where not hit);
    offset_mm: (N, 2) contact point in paddle coordinates (x right, y up), mm, for every ball."""

    hit: np.ndarray
    v: np.ndarray
    w: np.ndarray
    offset_mm: np.ndarray


@njit(cache=True, inline="always")
def _racket_one(px, py, pz, vx, vy, vz, wx, wy, wz, R, cx, cy, cz, ux_p, uy_p, uz_p, ox, oy, oz, r, paddle_radius,
                rubber, e0, e1, grip_alpha, mirror_e):
    """One ball against one paddle (R: its (3, 3) rotation): (hit, v (3), w (3), offset (2) m)."""
    nx, ny, nz = R[0, 2], R[1, 2], R[2, 2]
    rx, ry, rz = px - r * nx - cx, py - r * ny - cy, pz - r * nz - cz  # contact point from the centre
    lx = R[0, 0] * rx + R[1, 0] * ry + R[2, 0] * rz  # R^T r_offset: paddle coordinates
    ly = R[0, 1] * rx + R[1, 1] * ry + R[2, 1] * rz
    hit = np.hypot(lx, ly) <= paddle_radius
    # the contact point's velocity v_paddle + omega x r_offset, and the ball's relative to it
    vcx, vcy, vcz = ux_p + (oy * rz - oz * ry), uy_p + (oz * rx - ox * rz), uz_p + (ox * ry - oy * rx)
    ax, ay, az = vx - vcx, vy - vcy, vz - vcz
    v_n = ax * nx + ay * ny + az * nz
    hit = hit and v_n < 0  # only a ball moving into the face is struck
    if not hit:
        return False, vx, vy, vz, wx, wy, wz, lx, ly
    tx, ty, tz = ax - v_n * nx, ay - v_n * ny, az - v_n * nz
    if rubber:
        e = min(max(e0 - e1 * abs(v_n), 0.0), 1.0)
        alpha = grip_alpha
    else:
        e = mirror_e
        alpha = 0.0
    # the tangential impulse of _tangential_impulse: slip u = v_t - r (w x n)
    sx = tx - r * (wy * nz - wz * ny)
    sy = ty - r * (wz * nx - wx * nz)
    sz = tz - r * (wx * ny - wy * nx)
    k = SPIN_GAIN / r * alpha
    wox, woy, woz = wx + k * (ny * sz - nz * sy), wy + k * (nz * sx - nx * sz), wz + k * (nx * sy - ny * sx)
    tox, toy, toz = tx - alpha * sx, ty - alpha * sy, tz - alpha * sz
    en = e * v_n
    return True, vcx + tox - en * nx, vcy + toy - en * ny, vcz + toz - en * nz, wox, woy, woz, lx, ly


@njit(cache=True)
def _racket_kernel(P, V, W, Rs, Cs, Us, Os, r, paddle_radius, rubber, e0, e1, grip_alpha, mirror_e, hit, V_out,
                   W_out, off):
    """Every ball i against paddle i (the caller broadcasts the paddle's fields to one row per ball)."""
    for i in range(P.shape[0]):
        j = i
        res = _racket_one(P[i, 0], P[i, 1], P[i, 2], V[i, 0], V[i, 1], V[i, 2], W[i, 0], W[i, 1], W[i, 2], Rs[j],
                          Cs[j, 0], Cs[j, 1], Cs[j, 2], Us[j, 0], Us[j, 1], Us[j, 2], Os[j, 0], Os[j, 1], Os[j, 2],
                          r, paddle_radius, rubber, e0, e1, grip_alpha, mirror_e)
        hit[i] = res[0]
        V_out[i, 0], V_out[i, 1], V_out[i, 2] = res[1], res[2], res[3]
        W_out[i, 0], W_out[i, 1], W_out[i, 2] = res[4], res[5], res[6]
        off[i, 0], off[i, 1] = 1000.0 * res[7], 1000.0 * res[8]


def racket_contact(
    p: np.ndarray, v: np.ndarray, w: np.ndarray, paddle: PaddleState, params: PhysicsParams
) -> RacketResult:
    """Balls at p (N, 3) m touching the paddle face plane, with v (N, 3) m/s and w (N, 3) rad/s.

    The paddle's contact-point velocity is v_c = v_paddle + omega x r_offset. Relative to it the
    normal part reverses with e_r(v_n) = e0 - e1 |v_n| (inverted rubber) and the slip u meets a
    grip impulse k_p |u| (alpha = k_p / m); "mirror" uses e_r = 0.78 and no grip. A ball whose
    contact point lies farther than the paddle radius from the centre misses and keeps its state.
    Compiled (`_racket_kernel`, ball by ball); tests hold it to the scalar reference.
    """
    return racket_arrays(p, v, w, paddle.centre, paddle.rotation, paddle.velocity, paddle.omega, params)


def racket_arrays(p, v, w, centre, rotation, velocity, omega, params: PhysicsParams) -> RacketResult:
    """racket_contact on raw arrays (no PaddleState checks): for callers that build many paddles a second."""
    P, V, W = (np.ascontiguousarray(np.atleast_2d(np.asarray(a, np.float64))) for a in (p, v, w))
    n = P.shape[0]

    def each(a, shape: tuple[int, ...], name: str) -> np.ndarray:
        """One per ball, or one for all (broadcast here: each of the paddle's fields may be either)."""
        a = np.asarray(a, np.float64).reshape((-1, *shape))
        if a.shape[0] not in (1, n):
            raise ValueError(f"paddle {name}: expected 1 or {n} rows, got {a.shape[0]}")
        return np.ascontiguousarray(np.broadcast_to(a, (n, *shape)))

    Rs = each(rotation, (3, 3), "rotation")
    Cs, Us, Os = (each(a, (3,), k) for a, k in ((centre, "centre"), (velocity, "velocity"), (omega, "omega")))
    hit = np.empty(n, np.bool_)
    v_out, w_out, off = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 2))
    _racket_kernel(P, V, W, Rs, Cs, Us, Os, float(params.ball_radius), float(params.paddle_radius),
                   params.racket_model == "rubber", float(params.racket_restitution_0),
                   float(params.racket_restitution_slope), float(params.racket_grip / params.ball_mass),
                   float(params.mirror_restitution), hit, v_out, w_out, off)
    return RacketResult(hit=hit, v=v_out, w=w_out, offset_mm=off)
