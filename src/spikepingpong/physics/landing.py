"""Where a returned ball first comes down on the table's plane: a compiled flight for planning.

A stroke planner asks this hundreds of times a second, so it is one numba kernel over N balls: the
same RK4 step as the rollout (`flight._rk4_one`, the one physics), flown until the ball's centre comes
down through z = r (the table's plane, extended past its edges so that the answer is a smooth function
of the stroke), located inside the step on the cubic Hermite interpolant of the step's ends and then
integrated from the step's start to exactly there, as the rollout's events are. On the way it notes
the ball's height where it crosses the net's plane (y = 0).
It does not bounce, hit the net or stop at the floor: the caller judges the flight from what it
returns. `simulate` agrees with it to 1e-6 m (tests/test_planner.py).
"""

from __future__ import annotations

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.physics.contact import _racket_one, table_bounce
from spikepingpong.physics.flight import _rk4_one, kernel_constants
from spikepingpong.physics.params import PhysicsParams

LANDING_DT = 0.004  # s: RK4 at 4 ms is within 1e-7 mm of 1 ms over a return's flight (20 ms: 4e-5 mm)


@njit(cache=True, inline="always")
def _hermite(a, b, da, db, h, tau):
    """The cubic Hermite interpolant of values a, b with slopes da, db over a step h, at tau in [0, 1]."""
    t2, t3 = tau * tau, tau * tau * tau
    return ((2 * t3 - 3 * t2 + 1) * a + (t3 - 2 * t2 + tau) * h * da + (-2 * t3 + 3 * t2) * b
            + (t3 - t2) * h * db)


@njit(cache=True, inline="always")
def _locate(a, b, da, db, h, level):
    """tau in [0, 1] where the Hermite interpolant crosses `level` (a and b on either side), by bisection."""
    lo, hi = 0.0, 1.0
    up = b > a
    for _k in range(40):
        mid = 0.5 * (lo + hi)
        below = _hermite(a, b, da, db, h, mid) < level
        if below == up:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@njit(cache=True)
def _fly_kernel(P, V, W, h, t_max, z_down, y_stop, y_dir, spin_decay, drag_k, gravity, magnus, lift_scale,
                magnus_k, out):
    """Fly ball i of P, V, W (N, 3) until its centre comes down through z = z_down, or crosses
    y = y_stop moving in y_dir (NaN: no such plane), whichever is first. out[i] = (kind (0: neither
    within t_max, 1: z_down, 2: y_stop), t, p (3), v (3), w (3), z where it crossed y = 0 forwards)."""
    n_max = int(t_max / h) + 1
    for i in range(P.shape[0]):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        vx, vy, vz = V[i, 0], V[i, 1], V[i, 2]
        wx, wy, wz = W[i, 0], W[i, 1], W[i, 2]
        out[i, :] = np.nan
        out[i, 0] = 0.0
        t = 0.0
        for _ in range(n_max):
            r = _rk4_one(px, py, pz, vx, vy, vz, wx, wy, wz, h, spin_decay, drag_k, gravity, magnus, lift_scale,
                         magnus_k)
            qy, qz, uy, uz = r[1], r[2], r[4], r[5]
            if py < 0.0 <= qy and np.isnan(out[i, 11]):  # the net's plane, crossed forwards
                out[i, 11] = _hermite(pz, qz, vz, uz, h, _locate(py, qy, vy, uy, h, 0.0))
            tau, kind = 2.0, 0.0
            if pz > z_down >= qz:  # down through the plane
                tau, kind = _locate(pz, qz, vz, uz, h, z_down), 1.0
            if not np.isnan(y_stop) and (py - y_stop) * y_dir < 0.0 <= (qy - y_stop) * y_dir:
                ty = _locate(py, qy, vy, uy, h, y_stop)
                if ty < tau:
                    tau, kind = ty, 2.0
            if kind > 0:
                # as the rollout does: located on the step's Hermite, then integrated from the step's start
                # to exactly there
                e = _rk4_one(px, py, pz, vx, vy, vz, wx, wy, wz, tau * h, spin_decay, drag_k, gravity, magnus,
                             lift_scale, magnus_k)
                out[i, 0], out[i, 1] = kind, t + tau * h
                for c in range(9):
                    out[i, 2 + c] = e[c]
                break
            px, py, pz, vx, vy, vz, wx, wy, wz = r
            t += h


def _fly(p, v, w, params: PhysicsParams, dt: float, t_max: float, z_down: float, y_stop: float,
         y_dir: float) -> np.ndarray:
    P, V, W = (np.ascontiguousarray(np.atleast_2d(np.asarray(a, np.float64))) for a in (p, v, w))
    if not (P.shape == V.shape == W.shape and P.ndim == 2 and P.shape[1] == 3):
        raise ValueError(f"p, v, w: expected (N, 3) each, got {P.shape}, {V.shape}, {W.shape}")
    if not (dt > 0 and t_max > 0):
        raise ValueError(f"dt and t_max must be > 0 s, got {dt}, {t_max}")
    out = np.empty((P.shape[0], 12))
    _fly_kernel(P, V, W, float(dt), float(t_max), float(z_down), float(y_stop), float(y_dir),
                *kernel_constants(params), out)
    return out


def first_landing(p: np.ndarray, v: np.ndarray, w: np.ndarray, params: PhysicsParams, dt: float = LANDING_DT,
                  t_max: float = 2.0) -> dict[str, np.ndarray]:
    """Fly balls p, v, w (N, 3) (m, m/s, rad/s, world frame) until they come down to the table's plane.

    Returns {"xy": (N, 2) m, "t": (N,) s after the start, "z_net": (N,) m, the centre's height where it
    crossed y = 0 forwards (NaN if it never did), "landed": (N,) bool, False if still in the air after
    t_max}. Nothing is judged: the point may lie off the table, and the net is only measured."""
    out = _fly(p, v, w, params, dt, t_max, params.ball_radius, np.nan, 1.0)
    return {"xy": out[:, 2:4].copy(), "t": out[:, 1].copy(), "z_net": out[:, 11].copy(), "landed": out[:, 0] == 1}


def fly_to_plane(p: np.ndarray, v: np.ndarray, w: np.ndarray, params: PhysicsParams, y_stop: float,
                 y_dir: float = -1.0, dt: float = LANDING_DT, t_max: float = 2.0, max_bounces: int = 3
                 ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, int] | None:
    """One ball (3,) each, flown with its table bounces (`contact.table_bounce`) until its centre crosses
    y = y_stop moving in y_dir: (t s, p, v, w at the crossing, bounces), or None if it falls past the
    table or never gets there within t_max. The net is not modelled (use `simulate` for that)."""
    p, v, w = (np.asarray(a, np.float64).reshape(3) for a in (p, v, w))
    t, bounces = 0.0, 0
    while t < t_max and bounces <= max_bounces:
        o = _fly(p, v, w, params, dt, t_max - t, params.ball_radius, y_stop, y_dir)[0]
        if o[0] == 0:
            return None
        t += float(o[1])
        p, v, w = o[2:5].copy(), o[5:8].copy(), o[8:11].copy()
        if o[0] == 2:
            return t, p, v, w, bounces
        if abs(p[0]) > C.HALF_WIDTH or abs(p[1]) > C.HALF_LENGTH:
            return None  # down past the table's edge
        vb, wb = table_bounce(v[None], w[None], params)
        v, w = vb[0], wb[0]
        p = p + np.array([0.0, 0.0, 1e-9])  # just above the plane, so that the next flight leaves it
        bounces += 1
    return None


@njit(cache=True)
def _return_kernel(P, V, W, Rs, speeds, r, paddle_radius, rubber, e0, e1, grip_alpha, mirror_e, h, t_max,
                   spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k, out):
    """Ball 0 of P, V, W struck by each paddle Rs[j], its face centre at the ball's contact point moving at
    speeds[j] along its normal, then flown to the table's plane: out[j] = (hit, x, y, t, z_net, landed)."""
    one = np.empty((1, 12))
    for j in range(Rs.shape[0]):
        R = Rs[j]
        nx, ny, nz = R[0, 2], R[1, 2], R[2, 2]
        speed = speeds[j]
        res = _racket_one(P[0, 0], P[0, 1], P[0, 2], V[0, 0], V[0, 1], V[0, 2], W[0, 0], W[0, 1], W[0, 2], R,
                          P[0, 0] - r * nx, P[0, 1] - r * ny, P[0, 2] - r * nz, speed * nx, speed * ny, speed * nz,
                          0.0, 0.0, 0.0, r, paddle_radius, rubber, e0, e1, grip_alpha, mirror_e)
        out[j, 0] = 1.0 if res[0] else 0.0
        v2 = np.empty((1, 3))
        w2 = np.empty((1, 3))
        v2[0, 0], v2[0, 1], v2[0, 2] = res[1], res[2], res[3]
        w2[0, 0], w2[0, 1], w2[0, 2] = res[4], res[5], res[6]
        _fly_kernel(P, v2, w2, h, t_max, r, np.nan, 1.0, spin_decay, drag_k, gravity, magnus, lift_scale,
                    magnus_k, one)
        out[j, 1], out[j, 2], out[j, 3], out[j, 4], out[j, 5] = one[0, 2], one[0, 3], one[0, 1], one[0, 11], one[0, 0]


def return_constants(params: PhysicsParams, dt: float = LANDING_DT, t_max: float = 2.0) -> np.ndarray:
    """The racket's and the flight's constants as one float64 array, `_return_kernel`'s order from r on
    (a caller that evaluates many candidates passes this once)."""
    return np.array([params.ball_radius, params.paddle_radius, float(params.racket_model == "rubber"),
                     params.racket_restitution_0, params.racket_restitution_slope,
                     params.racket_grip / params.ball_mass, params.mirror_restitution, dt, t_max,
                     *kernel_constants(params)], np.float64)


@njit(cache=True)
def _return_packed(P, V, W, Rs, speeds, k, out):
    """`_return_kernel` with its constants packed by `return_constants`."""
    _return_kernel(P, V, W, Rs, speeds, k[0], k[1], k[2] > 0.5, k[3], k[4], k[5], k[6], k[7], k[8], k[9], k[10],
                   k[11], k[12] > 0.5, k[13], k[14], out)


def return_landing(p: np.ndarray, v: np.ndarray, w: np.ndarray, rotations: np.ndarray, speed,
                   params: PhysicsParams, dt: float = LANDING_DT, t_max: float = 2.0) -> dict[str, np.ndarray]:
    """One ball at p (3,) with v, w struck by M paddles (rotations (M, 3, 3), R_world_paddle), each met at
    its face centre and moving along its normal at `speed` m/s (one, or (M,)) with no rotation
    (`racket_contact`), then flown to the table's plane (`first_landing`): {"hit", "xy", "t", "z_net",
    "landed"}, one row a paddle."""
    P, V, W = (np.ascontiguousarray(np.asarray(a, np.float64).reshape(1, 3)) for a in (p, v, w))
    Rs = np.ascontiguousarray(np.asarray(rotations, np.float64).reshape(-1, 3, 3))
    speeds = np.ascontiguousarray(np.broadcast_to(np.asarray(speed, np.float64), (Rs.shape[0],)))
    out = np.empty((Rs.shape[0], 6))
    _return_kernel(P, V, W, Rs, speeds, float(params.ball_radius), float(params.paddle_radius),
                   params.racket_model == "rubber", float(params.racket_restitution_0),
                   float(params.racket_restitution_slope), float(params.racket_grip / params.ball_mass),
                   float(params.mirror_restitution), float(dt), float(t_max), *kernel_constants(params), out)
    return {"hit": out[:, 0] > 0.5, "xy": out[:, 1:3].copy(), "t": out[:, 3].copy(), "z_net": out[:, 4].copy(),
            "landed": out[:, 5] > 0.5}
