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
        eye = np.einsum("nji,njk->nik", R, R)
        if not (np.allclose(eye, np.eye(3), atol=1e-6) and np.all(np.linalg.det(R) > 0)):
            raise ValueError("PaddleState.rotation: expected proper rotations (orthonormal, det +1)")
        for name in ("centre", "rotation", "velocity", "omega"):
            if not np.all(np.isfinite(getattr(self, name))):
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


def racket_contact(
    p: np.ndarray, v: np.ndarray, w: np.ndarray, paddle: PaddleState, params: PhysicsParams
) -> RacketResult:
    """Balls at p (N, 3) m touching the paddle face plane, with v (N, 3) m/s and w (N, 3) rad/s.

    The paddle's contact-point velocity is v_c = v_paddle + omega x r_offset. Relative to it the
    normal part reverses with e_r(v_n) = e0 - e1 |v_n| (inverted rubber) and the slip u meets a
    grip impulse k_p |u| (alpha = k_p / m); "mirror" uses e_r = 0.78 and no grip. A ball whose
    contact point lies farther than the paddle radius from the centre misses and keeps its state.
    """
    p, v, w = (np.asarray(a, dtype=float) for a in (p, v, w))
    r = params.ball_radius
    n = np.broadcast_to(paddle.normal, p.shape)
    contact = p - r * n
    r_offset = contact - paddle.centre
    R = np.broadcast_to(paddle.rotation, (p.shape[0], 3, 3))
    local = np.einsum("nji,nj->ni", R, r_offset)  # R^T r_offset: paddle coordinates
    offset_mm = 1000.0 * local[:, :2]
    hit = np.hypot(local[:, 0], local[:, 1]) <= params.paddle_radius

    v_c = paddle.velocity + np.cross(paddle.omega, r_offset)
    v_rel = v - v_c
    v_n = np.einsum("ni,ni->n", v_rel, n)
    hit &= v_n < 0  # only a ball moving into the face is struck
    v_t = v_rel - v_n[:, None] * n
    if params.racket_model == "rubber":
        e_r = np.clip(params.racket_restitution_0 - params.racket_restitution_slope * np.abs(v_n), 0.0, 1.0)
        alpha = np.full(p.shape[0], params.racket_grip / params.ball_mass)
    else:
        e_r = np.full(p.shape[0], params.mirror_restitution)
        alpha = np.zeros(p.shape[0])
    v_t_out, w_out = _tangential_impulse(v_t, w, n, alpha, r)
    v_out = v_c + v_t_out - (e_r * v_n)[:, None] * n
    v_new = np.where(hit[:, None], v_out, v)
    w_new = np.where(hit[:, None], w_out, w)
    return RacketResult(hit=hit, v=v_new, w=w_new, offset_mm=offset_mm)
