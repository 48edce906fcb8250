"""A plain scalar reference of the ball physics, one ball at a time, for tests and the benchmark.

It follows DESIGN §4 line by line with Python floats and the math module, and locates events by
bisection on re-integrated RK4 sub-steps (to 1e-12 s): an independent method from the vectorised
code's Hermite root, so agreement between the two checks both. Do not use it for work: it is slow.
"""

from __future__ import annotations

import math

from spikepingpong import constants as C
from spikepingpong.physics.events import BOUNDS, EventKind
from spikepingpong.physics.params import PhysicsParams
from spikepingpong.physics.rollout import REST_SPEED, Status

Vec = tuple[float, float, float]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _norm(a: Vec) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def acceleration(v: Vec, w: Vec, prm: PhysicsParams) -> Vec:
    """g - k_D |v| v + (rho A / 2m) C_L(S) |v|^2 (w x v)/|w x v|, C_L = lift_max tanh(lift_slope S / lift_max)."""
    speed = _norm(v)
    a = [-prm.drag_k * speed * v[i] for i in range(3)]
    c = _cross(w, v)
    cn = _norm(c)
    if prm.has_magnus and cn > 0 and speed > 0:
        s = prm.ball_radius * cn / (speed * speed)  # spin parameter r |w x v^| / |v|
        c_l = prm.lift_max * math.tanh(prm.lift_slope * s / prm.lift_max)
        k = prm.lift_k * c_l * speed * speed / cn
        for i in range(3):
            a[i] += k * c[i]
    a[2] -= prm.gravity
    return (a[0], a[1], a[2])


def rk4(p: Vec, v: Vec, w: Vec, h: float, prm: PhysicsParams) -> tuple[Vec, Vec, Vec]:
    """Classical RK4 on (p, v); spin decays exactly, w(t) = w0 exp(-lambda t)."""
    def wt(s: float) -> Vec:
        f = math.exp(-prm.spin_decay * s)
        return (w[0] * f, w[1] * f, w[2] * f)

    def add(a: Vec, b: Vec, s: float) -> Vec:
        return (a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2])

    k1v = acceleration(v, wt(0), prm)
    k1p = v
    k2p = add(v, k1v, h / 2)
    k2v = acceleration(k2p, wt(h / 2), prm)
    k3p = add(v, k2v, h / 2)
    k3v = acceleration(k3p, wt(h / 2), prm)
    k4p = add(v, k3v, h)
    k4v = acceleration(k4p, wt(h), prm)
    p1 = tuple(p[i] + h / 6 * (k1p[i] + 2 * k2p[i] + 2 * k3p[i] + k4p[i]) for i in range(3))
    v1 = tuple(v[i] + h / 6 * (k1v[i] + 2 * k2v[i] + 2 * k3v[i] + k4v[i]) for i in range(3))
    return p1, v1, wt(h)  # type: ignore[return-value]


def table_bounce(v: Vec, w: Vec, prm: PhysicsParams) -> tuple[Vec, Vec]:
    """Nakashima et al. 2010 with n = +z: u = v_t - r (w x n); alpha = min(2/5, mu (1+e)|v_n|/|u|);
    e = e0 - e1 |v_n|, clipped to [0, 1]."""
    mu, r = prm.table_friction, prm.ball_radius
    e = min(max(prm.table_restitution - prm.table_restitution_slope * abs(v[2]), 0.0), 1.0)
    n = (0.0, 0.0, 1.0)
    v_t = (v[0], v[1], 0.0)
    wxn = _cross(w, n)
    u = (v_t[0] - r * wxn[0], v_t[1] - r * wxn[1], 0.0)
    slip = _norm(u)
    alpha = min(0.4, mu * (1 + e) * abs(v[2]) / slip) if slip > 0 else 0.0
    nxu = _cross(n, u)
    v_out = (v_t[0] - alpha * u[0], v_t[1] - alpha * u[1], -e * v[2])
    w_out = tuple(w[i] + 1.5 * alpha / r * nxu[i] for i in range(3))
    return v_out, w_out  # type: ignore[return-value]


def _surfaces(p: Vec, prm: PhysicsParams, stop_y: float | None, stop_dir: float, side: float):
    """(kind, g(p), valid(p)) for every event surface; g > 0 on the side the ball comes from."""
    r = prm.ball_radius
    out = [
        (EventKind.TABLE, lambda q: q[2] - r,
         lambda q: abs(q[0]) <= C.HALF_WIDTH and abs(q[1]) <= C.HALF_LENGTH),
        (EventKind.FLOOR, lambda q: q[2] - (C.FLOOR_Z + r), lambda q: True),
        (EventKind.NET, lambda q: side * q[1],
         lambda q: abs(q[0]) <= C.NET_HALF_LENGTH and 0 < q[2] < C.NET_HEIGHT + r),
        (EventKind.OUT, lambda q: BOUNDS[0] - q[0], lambda q: True),
        (EventKind.OUT, lambda q: BOUNDS[0] + q[0], lambda q: True),
        (EventKind.OUT, lambda q: BOUNDS[1] - q[1], lambda q: True),
        (EventKind.OUT, lambda q: BOUNDS[1] + q[1], lambda q: True),
        (EventKind.OUT, lambda q: BOUNDS[2] - q[2], lambda q: True),
    ]
    if stop_y is not None:
        out.append((EventKind.PLANE, lambda q: stop_dir * (stop_y - q[1]), lambda q: True))
    return out


def simulate(p: Vec, v: Vec, w: Vec, prm: PhysicsParams, duration: float, dt: float = 1e-3,
             stop_y: float | None = None, stop_dir: float = -1.0):
    """Fly one ball; returns (p, v, w, status, events) with events a list of (kind, t, p, v_out)."""
    status = Status.FLYING
    events: list[tuple[int, float, Vec, Vec]] = []
    t = 0.0
    for i in range(int(round(duration / dt))):
        remaining, start = dt, t
        for _ in range(4):
            side = math.copysign(1.0, p[1]) if p[1] != 0 else 0.0
            p1, v1, w1 = rk4(p, v, w, remaining, prm)
            best = None
            for kind, g, valid in _surfaces(p, prm, stop_y, stop_dir, side):
                if not (g(p) > 0 >= g(p1)):
                    continue
                lo, hi = 0.0, remaining
                while hi - lo > 1e-12:
                    mid = 0.5 * (lo + hi)
                    if g(rk4(p, v, w, mid, prm)[0]) > 0:
                        lo = mid
                    else:
                        hi = mid
                if valid(rk4(p, v, w, hi, prm)[0]) and (best is None or hi < best[0]):
                    best = (hi, kind)
            if best is None:
                p, v, w = p1, v1, w1
                break
            h_e, kind = best
            p, v, w = rk4(p, v, w, h_e, prm)
            start += h_e
            remaining -= h_e
            if kind == EventKind.TABLE:
                v, w = table_bounce(v, w, prm)
                events.append((kind, start, p, v))
                if v[2] < REST_SPEED:
                    return p, v, w, Status.REST, events
                continue
            events.append((kind, start, p, v))
            final = {EventKind.NET: Status.NET, EventKind.FLOOR: Status.FLOOR, EventKind.OUT: Status.OUT,
                     EventKind.PLANE: Status.PLANE}[EventKind(kind)]
            return p, v, w, final, events
        t = (i + 1) * dt
    return p, v, w, status, events


def racket_contact(p: Vec, v: Vec, w: Vec, centre: Vec, rotation: list[list[float]], v_paddle: Vec,
                   omega: Vec, prm: PhysicsParams) -> tuple[bool, Vec, Vec, tuple[float, float]]:
    """(hit, v_out, w_out, offset_mm) for one ball touching a paddle; rotation = R_world_paddle rows."""
    r = prm.ball_radius
    n = (rotation[0][2], rotation[1][2], rotation[2][2])
    contact = tuple(p[i] - r * n[i] for i in range(3))
    off = tuple(contact[i] - centre[i] for i in range(3))
    local = [sum(rotation[j][i] * off[j] for j in range(3)) for i in range(3)]  # R^T off
    offset_mm = (1000.0 * local[0], 1000.0 * local[1])
    spin_part = _cross(omega, off)  # type: ignore[arg-type]
    v_c = tuple(v_paddle[i] + spin_part[i] for i in range(3))
    v_rel = tuple(v[i] - v_c[i] for i in range(3))
    v_n = sum(v_rel[i] * n[i] for i in range(3))
    if math.hypot(local[0], local[1]) > prm.paddle_radius or v_n >= 0:
        return False, v, w, offset_mm
    v_t = tuple(v_rel[i] - v_n * n[i] for i in range(3))
    if prm.racket_model == "rubber":
        e_r = min(max(prm.racket_restitution_0 - prm.racket_restitution_slope * abs(v_n), 0.0), 1.0)
        alpha = prm.racket_grip / prm.ball_mass
    else:
        e_r, alpha = prm.mirror_restitution, 0.0
    wxn = _cross(w, n)
    u = tuple(v_t[i] - r * wxn[i] for i in range(3))
    nxu = _cross(n, u)  # type: ignore[arg-type]
    v_out = tuple(v_c[i] + v_t[i] - alpha * u[i] - e_r * v_n * n[i] for i in range(3))
    w_out = tuple(w[i] + 1.5 * alpha / r * nxu[i] for i in range(3))
    return True, v_out, w_out, offset_mm  # type: ignore[return-value]
