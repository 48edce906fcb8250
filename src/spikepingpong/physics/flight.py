"""Free flight: gravity, quadratic drag, saturating Magnus lift and spin decay, integrated by RK4.

Compiled (numba): `_rk4_one`, one ball's step, is the step every rollout, landing and predictor flies
(the rollout takes it for a group of balls at once, vectorised: `kernel._rk4_lanes`). The public
helpers here take component-major (3, N) arrays; ``rollout`` works in (N, 3).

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
    The compiled `_accel`, the one the rollout integrates.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    W = np.ascontiguousarray(W, dtype=np.float64)
    if V.shape != W.shape or V.ndim != 2 or V.shape[0] != 3:
        raise ValueError(f"V, W: expected two (3, N) arrays, got {V.shape} and {W.shape}")
    A = np.empty_like(V)
    _accel_kernel(V, W, *kernel_constants(params)[1:], A)
    return A


def rk4_step(
    P: np.ndarray, V: np.ndarray, W: np.ndarray, h: float | np.ndarray, params: PhysicsParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One classical RK4 step of length h (s; a scalar or one per ball, shape (N,)).

    P, V, W: (3, N) position m, velocity m/s, spin rad/s at the step's start. Returns new arrays
    with the state at its end: P(t+h) = P + h V + h^2/6 (A1 + A2 + A3) and
    V(t+h) = V + h/6 (A1 + 2 A2 + 2 A3 + A4), ball by ball (`_rk4_one`); spin decays exactly.
    """
    P, V, W = (np.ascontiguousarray(X, dtype=np.float64) for X in (P, V, W))
    out = (np.empty_like(P), np.empty_like(V), np.empty_like(W))
    hs = np.ascontiguousarray(np.broadcast_to(np.asarray(h, dtype=np.float64), (P.shape[1],)))
    _rk4_kernel(P, V, W, hs, *kernel_constants(params), *out)
    return out


# tanh(x) / x for |x| < 0.625: the rational form of the Cephes Math Library's tanh (S. L. Moshier,
# tanh.c): tanh(x) = x + x z P(z) / Q(z), z = x^2, relative error about 2e-16 there.
_TP = (-9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3)
_TQ = (1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3)
# exp(r) for |r| <= ln 2 / 2 and the two-part ln 2 of the range reduction: the Cephes Math Library's exp
# (S. L. Moshier, exp.c): exp(r) = 1 + 2 r P(r^2) / (Q(r^2) - r P(r^2)), relative error about 2e-16.
_EP = (1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1)
_EQ = (3.00198505138664455042e-6, 2.52448340349684104192e-3, 2.27265548208155028766e-1, 2.00000000000000000009e0)
_LN2_HI, _LN2_LO, _LOG2E = 6.93145751953125e-1, 1.42860682030941723212e-6, 1.4426950408889634073599
_EXP_MAX = 40.0  # tanh(y / 2) rounds to 1.0 for every y past ln(8 / eps) = 38.1


@njit(cache=True, inline="always")
def _exp_0_40(y):
    """exp(y) for 0 <= y <= 40 as a quotient (a, b), exp(y) = a / b (NaN gives NaN; a negative y would
    lose its 2^k: callers pass none), within 2 ulp of numpy's exp (`tests/test_physics_closed_form.py`).
    Written in arithmetic alone, with no call into libm, so that numba vectorises the rollout's lanes
    (`kernel._rk4_lanes`) through it: y = k ln 2 + r, exp(r) = (Q + r P) / (Q - r P) by Cephes' rational
    form, and 2^-k (0 <= k <= 58) on b as a product of exact powers of two, bit by bit, so that a stays
    near 1 (a caller's (a + b) x cannot overflow). The caller divides (once)."""
    kf = np.floor(_LOG2E * y + 0.5)
    r = (y - kf * _LN2_HI) - kf * _LN2_LO
    rr = r * r
    rp = r * ((_EP[0] * rr + _EP[1]) * rr + _EP[2])
    q = ((_EQ[0] * rr + _EQ[1]) * rr + _EQ[2]) * rr + _EQ[3]
    inv = 1.0
    for bit, power in ((32.0, 2.0 ** -32), (16.0, 2.0 ** -16), (8.0, 2.0 ** -8), (4.0, 2.0 ** -4), (2.0, 0.25),
                       (1.0, 0.5)):
        if kf >= bit:
            inv *= power
            kf -= bit
    return q + rp, (q - rp) * inv


@njit(cache=True, inline="always")
def _tanh_over_x(x):
    """tanh(x) / x for x >= 0, within 2e-15 relative of numpy's (`tests/test_physics_closed_form.py`),
    finite at 0 (where it is 1). Above 0.625, tanh x = (E - 1) / (E + 1) with E = exp(2x) = a / b
    (`_exp_0_40`): (a - b) / ((a + b) x), one division and no cancellation worth the name (E > 3.4); the
    argument is held at 40, past y = ln(8 / eps) = 38.1 where the quotient rounds to 1.0. Cheaper than
    libm's tanh or exp (the Magnus term's largest cost), and vectorisable."""
    if x < 0.625:
        z = x * x
        return 1.0 + z * ((_TP[0] * z + _TP[1]) * z + _TP[2]) / (((z + _TQ[0]) * z + _TQ[1]) * z + _TQ[2])
    y = 2.0 * x
    if y > _EXP_MAX:
        y = _EXP_MAX
    a, b = _exp_0_40(y)
    return (a - b) / ((a + b) * x)


@njit(cache=True, inline="always")
def _accel(vx, vy, vz, wx, wy, wz, drag_k, gravity, magnus, lift_scale, magnus_k):
    """One ball's acceleration (see `acceleration`)."""
    s2 = vx * vx + vy * vy + vz * vz
    f = -drag_k * np.sqrt(s2)
    ax, ay, az = vx * f, vy * f, vz * f
    if magnus:
        cx = wy * vz - wz * vy
        cy = wz * vx - wx * vz
        cz = wx * vy - wy * vx
        x = np.sqrt(cx * cx + cy * cy + cz * cz) * lift_scale
        x = x / (s2 + _TINY)
        g = _tanh_over_x(x) * magnus_k
        ax += cx * g
        ay += cy * g
        az += cz * g
    return ax, ay, az - gravity


@njit(cache=True, inline="always")
def _rk4_one(px, py, pz, vx, vy, vz, wx, wy, wz, hi, spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k):
    """One ball's RK4 step of hi (s): the new (px, py, pz, vx, vy, vz, wx, wy, wz); spin decays exactly.
    Position does not enter the dynamics, so only velocity stages are evaluated (the scalar reference,
    `reference.py`, agrees to 1e-12 m)."""
    if spin_decay > 0:
        d = np.exp(-0.5 * spin_decay * hi)
    else:
        d = 1.0
    return _rk4_decayed(px, py, pz, vx, vy, vz, wx, wy, wz, hi, d, drag_k, gravity, magnus, lift_scale, magnus_k)


@njit(cache=True, inline="always")
def _rk4_decayed(px, py, pz, vx, vy, vz, wx, wy, wz, hi, d, drag_k, gravity, magnus, lift_scale, magnus_k):
    """`_rk4_one` given d = exp(-spin_decay hi / 2), the spin's decay over half the step (the rollout's
    lanes share one step, so they take d once; the same operations, so the same numbers)."""
    hx, hy, hz = wx * d, wy * d, wz * d  # the half-step spin
    ex, ey, ez = hx * d, hy * d, hz * d  # the end spin
    a1 = _accel(vx, vy, vz, wx, wy, wz, drag_k, gravity, magnus, lift_scale, magnus_k)
    hh = 0.5 * hi
    a2 = _accel(vx + a1[0] * hh, vy + a1[1] * hh, vz + a1[2] * hh, hx, hy, hz, drag_k, gravity, magnus,
                lift_scale, magnus_k)
    a3 = _accel(vx + a2[0] * hh, vy + a2[1] * hh, vz + a2[2] * hh, hx, hy, hz, drag_k, gravity, magnus,
                lift_scale, magnus_k)
    a4 = _accel(vx + a3[0] * hi, vy + a3[1] * hi, vz + a3[2] * hi, ex, ey, ez, drag_k, gravity, magnus,
                lift_scale, magnus_k)
    sx, sy, sz = a2[0] + a3[0], a2[1] + a3[1], a2[2] + a3[2]
    h6, hh6 = hi / 6.0, hi * hi / 6.0
    return (vx * hi + px + (a1[0] + sx) * hh6, vy * hi + py + (a1[1] + sy) * hh6, vz * hi + pz + (a1[2] + sz) * hh6,
            (a4[0] + a1[0] + sx + sx) * h6 + vx, (a4[1] + a1[1] + sy + sy) * h6 + vy,
            (a4[2] + a1[2] + sz + sz) * h6 + vz, ex, ey, ez)


@njit(cache=True)
def _accel_kernel(V, W, drag_k, gravity, magnus, lift_scale, magnus_k, A):
    """A[:, i] <- the acceleration of ball i (columns of the (3, n) arrays)."""
    for i in range(V.shape[1]):
        a = _accel(V[0, i], V[1, i], V[2, i], W[0, i], W[1, i], W[2, i], drag_k, gravity, magnus, lift_scale, magnus_k)
        A[0, i], A[1, i], A[2, i] = a[0], a[1], a[2]


@njit(cache=True)
def _rk4_kernel(P, V, W, h, spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k, P_out, V_out, W_out):
    """RK4 of every ball (columns of the (3, n) arrays) over its own step h[i]; spin decays exactly."""
    for i in range(P.shape[1]):
        r = _rk4_one(P[0, i], P[1, i], P[2, i], V[0, i], V[1, i], V[2, i], W[0, i], W[1, i], W[2, i], h[i],
                     spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k)
        P_out[0, i], P_out[1, i], P_out[2, i] = r[0], r[1], r[2]
        V_out[0, i], V_out[1, i], V_out[2, i] = r[3], r[4], r[5]
        W_out[0, i], W_out[1, i], W_out[2, i] = r[6], r[7], r[8]


def kernel_constants(params: PhysicsParams) -> tuple[float, float, float, bool, float, float]:
    """(spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k): what the compiled kernels take."""
    magnus = bool(params.has_magnus)
    lift_scale = params.lift_slope * params.ball_radius / params.lift_max if magnus else 0.0
    return (float(params.spin_decay), float(params.drag_k), float(params.gravity), magnus, float(lift_scale),
            float(params.magnus_k) if magnus else 0.0)
