"""Free flight: gravity, quadratic drag, saturating Magnus lift and spin decay, integrated by RK4.

Arrays here are component-major, (3, N): one contiguous row per axis keeps every operation a single
vectorised pass. ``rollout`` converts from and to the public (N, 3) layout.

Spin obeys dw/dt = -lambda w, which does not depend on position or velocity, so it is integrated
exactly (w(t + s) = w(t) exp(-lambda s)) and sampled at each RK4 stage time.
"""

from __future__ import annotations

import numpy as np

from spikepingpong._jit import njit
from spikepingpong.physics.params import PhysicsParams

_TINY = 1e-300  # keeps 0/0 out of the Magnus term where w x v = 0 (the term is then 0 anyway)


def acceleration(V: np.ndarray, W: np.ndarray, params: PhysicsParams) -> np.ndarray:
    """Ball acceleration (3, N) m/s^2 for velocities V (3, N) m/s and spins W (3, N) rad/s.

    a = g - k_D |v| v + a_M (DESIGN §4). With x = lift_slope S / lift_max the Magnus term is
    a_M = k_M (w x v) tanh(x) / x, k_M = (rho A / 2m) lift_slope r: exactly the saturating law
    C_L(S) = lift_max tanh(lift_slope S / lift_max), written so that it stays finite as S -> 0.
    """
    ws = Integrator(V.shape[1], params)
    A = np.empty_like(V, dtype=float)
    ws.acceleration_into(np.asarray(V, float), np.asarray(W, float), A)
    return A


def rk4_step(
    P: np.ndarray, V: np.ndarray, W: np.ndarray, h: float | np.ndarray, params: PhysicsParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One classical RK4 step of length h (s; a scalar or one per ball, shape (N,)).

    P, V, W: (3, N) position m, velocity m/s, spin rad/s at the step's start. Returns new arrays
    with the state at its end.
    """
    out = (np.empty_like(P, dtype=float), np.empty_like(V, dtype=float), np.empty_like(W, dtype=float))
    Integrator(P.shape[1], params).step(P, V, W, h, *out)
    return out


@njit(cache=True, inline="always")
def _accel(vx, vy, vz, wx, wy, wz, drag_k, gravity, magnus, lift_scale, inv_magnus_k):
    """One ball's acceleration, the same operations in the same order as Integrator.acceleration_into."""
    s2 = vx * vx + vy * vy + vz * vz
    f = -drag_k * np.sqrt(s2)
    ax, ay, az = vx * f, vy * f, vz * f
    if magnus:
        cx = wy * vz - wz * vy
        cy = wz * vx - wx * vz
        cz = wx * vy - wy * vx
        x = np.sqrt(cx * cx + cy * cy + cz * cz) * lift_scale
        x = x / (s2 + _TINY)
        g = np.tanh(x) / (x * inv_magnus_k + _TINY)
        ax += cx * g
        ay += cy * g
        az += cz * g
    return ax, ay, az - gravity


@njit(cache=True, inline="always")
def _rk4_one(px, py, pz, vx, vy, vz, wx, wy, wz, hi, spin_decay, drag_k, gravity, magnus, lift_scale, inv_magnus_k):
    """One ball's RK4 step of hi (s): the new (px, py, pz, vx, vy, vz, wx, wy, wz); spin decays exactly.
    The operations of the NumPy formulation, in the same order (the scalar reference agrees to 1e-12 m)."""
    if spin_decay > 0:
        d = np.exp(-0.5 * spin_decay * hi)
    else:
        d = 1.0
    hx, hy, hz = wx * d, wy * d, wz * d  # the half-step spin
    ex, ey, ez = hx * d, hy * d, hz * d  # the end spin
    a1 = _accel(vx, vy, vz, wx, wy, wz, drag_k, gravity, magnus, lift_scale, inv_magnus_k)
    hh = 0.5 * hi
    a2 = _accel(vx + a1[0] * hh, vy + a1[1] * hh, vz + a1[2] * hh, hx, hy, hz, drag_k, gravity, magnus,
                lift_scale, inv_magnus_k)
    a3 = _accel(vx + a2[0] * hh, vy + a2[1] * hh, vz + a2[2] * hh, hx, hy, hz, drag_k, gravity, magnus,
                lift_scale, inv_magnus_k)
    a4 = _accel(vx + a3[0] * hi, vy + a3[1] * hi, vz + a3[2] * hi, ex, ey, ez, drag_k, gravity, magnus,
                lift_scale, inv_magnus_k)
    sx, sy, sz = a2[0] + a3[0], a2[1] + a3[1], a2[2] + a3[2]
    h6, hh6 = hi / 6.0, hi * hi / 6.0
    return (vx * hi + px + (a1[0] + sx) * hh6, vy * hi + py + (a1[1] + sy) * hh6, vz * hi + pz + (a1[2] + sz) * hh6,
            (a4[0] + a1[0] + sx + sx) * h6 + vx, (a4[1] + a1[1] + sy + sy) * h6 + vy,
            (a4[2] + a1[2] + sz + sz) * h6 + vz, ex, ey, ez)


@njit(cache=True)
def _rk4_kernel(P, V, W, h, spin_decay, drag_k, gravity, magnus, lift_scale, inv_magnus_k, P_out, V_out, W_out):
    """RK4 of every ball (columns of the (3, n) arrays) over its own step h[i]; spin decays exactly."""
    for i in range(P.shape[1]):
        r = _rk4_one(P[0, i], P[1, i], P[2, i], V[0, i], V[1, i], V[2, i], W[0, i], W[1, i], W[2, i], h[i],
                     spin_decay, drag_k, gravity, magnus, lift_scale, inv_magnus_k)
        P_out[0, i], P_out[1, i], P_out[2, i] = r[0], r[1], r[2]
        V_out[0, i], V_out[1, i], V_out[2, i] = r[3], r[4], r[5]
        W_out[0, i], W_out[1, i], W_out[2, i] = r[6], r[7], r[8]


def kernel_constants(params: PhysicsParams) -> tuple[float, float, float, bool, float, float]:
    """(spin_decay, drag_k, gravity, magnus, lift_scale, inv_magnus_k): what the compiled kernels take."""
    magnus = bool(params.has_magnus)
    lift_scale = params.lift_slope * params.ball_radius / params.lift_max if magnus else 0.0
    return (float(params.spin_decay), float(params.drag_k), float(params.gravity), magnus, float(lift_scale),
            1.0 / params.magnus_k if magnus else 0.0)


class Integrator:
    """RK4 for a fixed number n of balls, reusing its work arrays between calls.

    This is the rollout's inner loop: every pass is in place, so no array is allocated per step.
    Position does not enter the dynamics, so only velocity stages are evaluated and
    P(t+h) = P + h V + h^2/6 (A1 + A2 + A3) is the RK4 combination of the velocity stages.
    """

    def __init__(self, n: int, params: PhysicsParams):
        self.params = params
        self.n = n
        self._A = [np.empty((3, n)) for _ in range(4)]
        self._Vs = np.empty((3, n))
        self._Wh = np.empty((3, n))
        self._cross = np.empty((3, n))
        self._s2 = np.empty(n)
        self._x = np.empty(n)
        self._f = np.empty(n)
        self._lift_scale = params.lift_slope * params.ball_radius / params.lift_max if params.has_magnus else 0.0
        self._inv_magnus_k = 1.0 / params.magnus_k if params.has_magnus else 0.0

    def acceleration_into(self, V: np.ndarray, W: np.ndarray, A: np.ndarray) -> None:
        """A <- acceleration(V, W), shapes (3, n)."""
        p = self.params
        s2, x, f = self._s2, self._x, self._f
        np.einsum("ij,ij->j", V, V, out=s2)
        np.sqrt(s2, out=f)
        f *= -p.drag_k
        np.multiply(V, f, out=A)
        if p.has_magnus:
            Cr = self._cross  # w x v
            np.multiply(W[1], V[2], out=Cr[0])
            np.multiply(W[2], V[1], out=x)
            Cr[0] -= x
            np.multiply(W[2], V[0], out=Cr[1])
            np.multiply(W[0], V[2], out=x)
            Cr[1] -= x
            np.multiply(W[0], V[1], out=Cr[2])
            np.multiply(W[1], V[0], out=x)
            Cr[2] -= x
            # x = lift_slope r |w x v| / (lift_max |v|^2); factor = k_M tanh(x) / x
            np.einsum("ij,ij->j", Cr, Cr, out=x)
            np.sqrt(x, out=x)
            x *= self._lift_scale
            s2 += _TINY
            x /= s2
            np.tanh(x, out=f)
            x *= self._inv_magnus_k
            x += _TINY
            f /= x
            Cr *= f
            A += Cr
        A[2] -= p.gravity

    def step(self, P: np.ndarray, V: np.ndarray, W: np.ndarray, h: float | np.ndarray,
             P_out: np.ndarray, V_out: np.ndarray, W_out: np.ndarray) -> None:
        """(P_out, V_out, W_out) <- one RK4 step of h from (P, V, W); the outputs must not alias the inputs.

        Compiled (`_rk4_kernel`): the combination P(t+h) = P + h V + h^2/6 (A1 + A2 + A3) and
        V(t+h) = V + h/6 (A1 + 2 A2 + 2 A3 + A4), ball by ball, with no array made per step."""
        p = self.params
        hs = np.broadcast_to(np.asarray(h, dtype=np.float64), (P.shape[1],))
        _rk4_kernel(np.ascontiguousarray(P, dtype=np.float64), np.ascontiguousarray(V, dtype=np.float64),
                    np.ascontiguousarray(W, dtype=np.float64), np.ascontiguousarray(hs), float(p.spin_decay),
                    float(p.drag_k), float(p.gravity), bool(p.has_magnus), float(self._lift_scale),
                    float(self._inv_magnus_k), P_out, V_out, W_out)
