"""The rollout's compiled kernel: every ball flown step by step with its events, in numba.

Balls fly in groups of LANES in lock step: each 1 ms RK4 step (`flight._rk4_one`'s) is taken for the whole
group in one loop that numba vectorises (`_rk4_lanes`: the Magnus term's tanh is plain arithmetic for
this), and each ball whose step may hold an event is then resolved on its own. A ball's numbers are the
same alone or in any lane (the same operations in the same order; a test holds them equal). When a step may
cross an event surface, the crossing's fraction of the step is the root of the surface's function on
the step's cubic Hermite interpolant (safeguarded Newton from the secant guess, as `events.py`
describes), the ball is integrated from the step's start to exactly the crossing, the event is applied
(the table bounce, the racket contact `contact._racket_one`, or a terminal event), and the rest of the
step is integrated from there, up to `MAX_EVENTS_PER_STEP` events a step. Surfaces are offered in a fixed
order (table, floor, net, the bounds, the stop plane, the racket) and the earliest crossing wins, the first
offered on a tie.

Events are written into preallocated arrays; when they would overflow, the kernel says so and the caller
runs it again with room for more (a rollout is a pure function of its inputs, so the rerun is the same).
"""

from __future__ import annotations

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.physics.contact import ROLLING_ALPHA, SPIN_GAIN, _racket_one
from spikepingpong.physics.events import BOUNDS, EventKind
from spikepingpong.physics.flight import _rk4_decayed, _rk4_one


def _host_has(feature: str) -> bool:
    try:
        import llvmlite.binding as llvm

        return bool(llvm.get_host_cpu_features().get(feature, False))
    except Exception:  # noqa: BLE001  (no feature list: the narrower choice still works, a little slower)
        return False


MAX_EVENTS_PER_STEP = 4
# balls flown side by side in `fly_kernel`. numba's LLVM vectorises the lanes' loop in blocks of (vector
# width) x (interleave, up to 4) balls and runs a shorter group through its scalar remainder: 4 x 4 with
# AVX2's four float64, 8 x 4 with AVX-512's eight. (Measured with AVX2: 8 lanes ran at the scalar speed, 16 at 3.3x.)
LANES = 32 if _host_has("avx512f") else 16
NEWTON_ITERATIONS = 2  # see events.py: two reach ~1e-19 of the step
REST_SPEED = 0.05  # m/s: a bounce leaving slower than this ends the flight (the ball would roll)

# event kinds and statuses (the values of events.EventKind and rollout.Status)
K_TABLE, K_NET, K_FLOOR, K_OUT, K_RACKET, K_PLANE = (int(EventKind.TABLE), int(EventKind.NET), int(EventKind.FLOOR),
                                                     int(EventKind.OUT), int(EventKind.RACKET), int(EventKind.PLANE))
S_FLYING, S_NET, S_FLOOR, S_OUT, S_PLANE, S_REST = 0, 1, 2, 3, 4, 5

_HALF_WIDTH, _HALF_LENGTH = C.HALF_WIDTH, C.HALF_LENGTH
_NET_HALF_LENGTH, _NET_HEIGHT, _FLOOR_Z = C.NET_HALF_LENGTH, C.NET_HEIGHT, C.FLOOR_Z
_BX, _BY, _BZ = BOUNDS


@njit(cache=True, inline="always")
def _hermite_root(g0, g1, d0, d1, h):
    lo, hi = 0.0, 1.0
    m0, m1 = d0 * h, d1 * h
    tau = g0 / (g0 - g1)
    tau = min(max(tau, 0.0), 1.0)
    for _ in range(NEWTON_ITERATIONS):
        t2 = tau * tau
        t3 = t2 * tau
        f = (2 * t3 - 3 * t2 + 1) * g0 + (t3 - 2 * t2 + tau) * m0 + (3 * t2 - 2 * t3) * g1 + (t3 - t2) * m1
        df = 6 * (t2 - tau) * (g0 - g1) + (3 * t2 - 4 * tau + 1) * m0 + (3 * t2 - 2 * tau) * m1
        if f > 0:
            lo = tau
        else:
            hi = tau
        if df != 0.0:
            newton = tau - f / df
        else:
            newton = np.nan
        if not np.isfinite(newton) or newton < lo or newton > hi:
            tau = 0.5 * (lo + hi)
        else:
            tau = newton
    return tau


@njit(cache=True, inline="always")
def _hermite(p0, v0, p1, v1, tau, h):
    t2 = tau * tau
    t3 = t2 * tau
    return (2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + tau) * h * v0 + (3 * t2 - 2 * t3) * p1 + (t3 - t2) * h * v1


@njit(cache=True, inline="always")
def _quick(p0y, p0z, p1x, p1y, p1z, r, has_stop, sy, has_paddle):
    """A cheap superset test: may this step cross any event surface?"""
    if has_paddle:
        return True
    if (p1z <= r and p0z > r) or p1z <= _FLOOR_Z + r:
        return True
    if p0y * p1y <= 0 and min(p0z, p1z) < _NET_HEIGHT + r + 0.01:
        return True
    if abs(p1x) >= _BX or abs(p1y) >= _BY or p1z >= _BZ:
        return True
    return has_stop and (p0y - sy) * (p1y - sy) <= 0


@njit(cache=True)
def _earliest(a, b, h, r, has_stop, sy, sd, has_paddle, R, cx, cy, cz, ux, uy, uz, paddle_radius):
    """(tau, kind) of the earliest event between a = (p, v) and b = (p, v) h s later; tau inf: none.
    The paddle (R, centre c, velocity u) is where it is at the step's start."""
    best, kind = np.inf, 0
    p0x, p0y, p0z, v0x, v0y, v0z = a[0], a[1], a[2], a[3], a[4], a[5]
    p1x, p1y, p1z, v1x, v1y, v1z = b[0], b[1], b[2], b[3], b[4], b[5]
    # the table's plane, where the centre is over the table
    g0, g1 = p0z - r, p1z - r
    if g0 > 0 and g1 <= 0:
        tau = _hermite_root(g0, g1, v0z, v1z, h)
        qx, qy = _hermite(p0x, v0x, p1x, v1x, tau, h), _hermite(p0y, v0y, p1y, v1y, tau, h)
        if abs(qx) <= _HALF_WIDTH and abs(qy) <= _HALF_LENGTH and tau < best:
            best, kind = tau, K_TABLE
    fz = _FLOOR_Z + r
    g0, g1 = p0z - fz, p1z - fz
    if g0 > 0 and g1 <= 0:
        tau = _hermite_root(g0, g1, v0z, v1z, h)
        if tau < best:
            best, kind = tau, K_FLOOR
    # the net's plane y = 0, from the side the ball is on, where the net is
    side = 1.0 if p0y > 0 else (-1.0 if p0y < 0 else 0.0)
    g0, g1 = side * p0y, side * p1y
    if g0 > 0 and g1 <= 0:
        tau = _hermite_root(g0, g1, side * v0y, side * v1y, h)
        qx, qz = _hermite(p0x, v0x, p1x, v1x, tau, h), _hermite(p0z, v0z, p1z, v1z, tau, h)
        if abs(qx) <= _NET_HALF_LENGTH and qz > 0 and qz < _NET_HEIGHT + r and tau < best:
            best, kind = tau, K_NET
    # the bounds box: x, y either way, then the top
    for axis in range(2):
        bound = _BX if axis == 0 else _BY
        q0, q1, w0, w1 = (p0x, p1x, v0x, v1x) if axis == 0 else (p0y, p1y, v0y, v1y)
        for s in (1.0, -1.0):
            g0, g1 = bound - s * q0, bound - s * q1
            if g0 > 0 and g1 <= 0:
                tau = _hermite_root(g0, g1, -s * w0, -s * w1, h)
                if tau < best:
                    best, kind = tau, K_OUT
    g0, g1 = _BZ - p0z, _BZ - p1z
    if g0 > 0 and g1 <= 0:
        tau = _hermite_root(g0, g1, -v0z, -v1z, h)
        if tau < best:
            best, kind = tau, K_OUT
    if has_stop:  # positive before the plane, for a ball travelling in sd (+1 or -1 along y)
        g0, g1 = sd * (sy - p0y), sd * (sy - p1y)
        if g0 > 0 and g1 <= 0:
            tau = _hermite_root(g0, g1, -sd * v0y, -sd * v1y, h)
            if tau < best:
                best, kind = tau, K_PLANE
    if has_paddle:
        nx, ny, nz = R[0, 2], R[1, 2], R[2, 2]
        g0 = nx * (p0x - cx) + ny * (p0y - cy) + nz * (p0z - cz) - r
        g1 = nx * (p1x - cx - ux * h) + ny * (p1y - cy - uy * h) + nz * (p1z - cz - uz * h) - r
        if g0 > 0 and g1 <= 0:
            d0 = nx * (v0x - ux) + ny * (v0y - uy) + nz * (v0z - uz)
            d1 = nx * (v1x - ux) + ny * (v1y - uy) + nz * (v1z - uz)
            tau = _hermite_root(g0, g1, d0, d1, h)
            qx = _hermite(p0x, v0x, p1x, v1x, tau, h)
            qy = _hermite(p0y, v0y, p1y, v1y, tau, h)
            qz = _hermite(p0z, v0z, p1z, v1z, tau, h)
            # the face is a disc: a contact point outside it passes by
            ox = qx - r * nx - (cx + ux * (tau * h))
            oy = qy - r * ny - (cy + uy * (tau * h))
            oz = qz - r * nz - (cz + uz * (tau * h))
            dn = ox * nx + oy * ny + oz * nz
            ox, oy, oz = ox - dn * nx, oy - dn * ny, oz - dn * nz
            if ox * ox + oy * oy + oz * oz <= paddle_radius * paddle_radius and tau < best:
                best, kind = tau, K_RACKET
    return best, kind


@njit(cache=True, error_model="numpy")
def _rk4_lanes(S, Q, dt, d, drag_k, gravity, magnus, lift_scale, magnus_k):
    """Q[:, l] <- one dt step of lane l's state S[:, l] (p, v, w in rows), for every lane at once: a loop
    numba vectorises (the division model is numpy's, and `_tanh_over_x` calls nothing)."""
    for m in range(S.shape[1]):  # (a trip count known only at run time: numba's LLVM vectorises this loop, and
        q = _rk4_decayed(S[0, m], S[1, m], S[2, m], S[3, m], S[4, m], S[5, m], S[6, m], S[7, m], S[8, m], dt, d,
                         drag_k, gravity, magnus, lift_scale, magnus_k)  # unrolls a constant one instead)
        Q[0, m], Q[1, m], Q[2, m], Q[3, m], Q[4, m], Q[5, m], Q[6, m], Q[7, m], Q[8, m] = q


@njit(cache=True, inline="always")
def _record(rec_p, rec_v, row, i0, lanes, S):
    """Row `row` of the recorded path <- the positions and velocities of a group's first `lanes` lanes."""
    for l in range(lanes):
        for c in range(3):
            rec_p[row, i0 + l, c] = S[c, l]
            rec_v[row, i0 + l, c] = S[3 + c, l]


@njit(cache=True, error_model="numpy")
def fly_kernel(P, V, W, status, t0, dt, n_steps, record_every, rec_p, rec_v, k,
               has_stop, stop_y, stop_dir, has_paddle, pad_c, pad_R, pad_u, pad_o,
               r, e0, e1, mu, paddle_radius, rubber, re0, re1, grip_alpha, mirror_e,
               ev_ball, ev_kind, ev_t, ev_p, ev_vin, ev_vout, ev_wout, ev_off):
    """Fly the balls (P, V, W (N, 3), status (N,), in place) for n_steps of dt from t0; k: the flight
    constants (spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k). Paddle fields have 1 row
    (shared) or N. Returns the number of events written, or -1 when the event arrays were too small.

    Balls fly LANES at a time in lock step: each grid step is taken for all lanes at once (`_rk4_lanes`,
    vectorised), then each lane whose step may hold an event is resolved on its own, as before. A ball's
    numbers do not depend on its lane or its companions (the same operations; tests hold it to flying
    alone). Events are written in step order across a group's lanes; `rollout.simulate` sorts them."""
    spin_decay, drag_k, gravity, lift_scale, magnus_k = k[0], k[1], k[2], k[4], k[5]
    magnus = k[3] != 0.0
    d_step = np.exp(-0.5 * spin_decay * dt) if spin_decay > 0 else 1.0  # as `_rk4_one` takes it for dt
    n = P.shape[0]
    cap = ev_t.shape[0]
    count = 0
    a = np.empty(6)
    b = np.empty(6)
    width = max(1, min(LANES, n))  # (fewer balls than lanes: no lane flies for nothing; none: no group)
    S = np.empty((9, width))
    Q = np.empty((9, width))
    st = np.empty(width, np.int64)
    for i0 in range(0, n, width):
        lanes = min(width, n - i0)
        for l in range(width):  # lanes past the last ball fly a copy of the group's first and are never read
            i = i0 + l if l < lanes else i0
            S[0, l], S[1, l], S[2, l], S[3, l], S[4, l], S[5, l], S[6, l], S[7, l], S[8, l] = \
                P[i, 0], P[i, 1], P[i, 2], V[i, 0], V[i, 1], V[i, 2], W[i, 0], W[i, 1], W[i, 2]
            st[l] = status[i] if l < lanes else S_REST
        if record_every > 0:
            _record(rec_p, rec_v, 0, i0, lanes, S)
        for step in range(n_steps):
            flying = 0
            for l in range(lanes):
                if st[l] == S_FLYING:
                    flying += 1
            if flying == 0 and record_every == 0:
                break
            if flying > 0:
                _rk4_lanes(S, Q, dt, d_step, drag_k, gravity, magnus, lift_scale, magnus_k)
            t = t0 + step * dt
            for l in range(lanes):
                if st[l] != S_FLYING:
                    continue
                i = i0 + l
                j = i if pad_c.shape[0] > 1 else 0
                sy = stop_y[i] if has_stop else 0.0
                sd = stop_dir[i] if has_stop else 0.0
                q = (Q[0, l], Q[1, l], Q[2, l], Q[3, l], Q[4, l], Q[5, l], Q[6, l], Q[7, l], Q[8, l])
                if _quick(S[1, l], S[2, l], q[0], q[1], q[2], r, has_stop, sy, has_paddle):
                    # the step may hold events: resolve them in order
                    cur = (S[0, l], S[1, l], S[2, l], S[3, l], S[4, l], S[5, l], S[6, l], S[7, l], S[8, l])
                    remaining, elapsed = dt, 0.0
                    first = True
                    resolved = False
                    for _ in range(MAX_EVENTS_PER_STEP):
                        if not first:
                            q = _rk4_one(cur[0], cur[1], cur[2], cur[3], cur[4], cur[5], cur[6], cur[7], cur[8],
                                         remaining, spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k)
                            if not _quick(cur[1], cur[2], q[0], q[1], q[2], r, has_stop, sy, has_paddle):
                                cur = q
                                resolved = True
                                break
                        first = False
                        since = t - t0 + elapsed  # the paddle moves with its velocity from t0
                        cx = pad_c[j, 0] + pad_u[j, 0] * since
                        cy = pad_c[j, 1] + pad_u[j, 1] * since
                        cz = pad_c[j, 2] + pad_u[j, 2] * since
                        for m in range(6):
                            a[m] = cur[m]
                            b[m] = q[m]
                        tau, kind = _earliest(a, b, remaining, r, has_stop, sy, sd, has_paddle, pad_R[j], cx, cy, cz,
                                              pad_u[j, 0], pad_u[j, 1], pad_u[j, 2], paddle_radius)
                        if kind == 0:
                            cur = q
                            resolved = True
                            break
                        h_e = tau * remaining
                        e = _rk4_one(cur[0], cur[1], cur[2], cur[3], cur[4], cur[5], cur[6], cur[7], cur[8], h_e,
                                     spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k)
                        t_e = t + elapsed + h_e
                        ox_, oy_, oz_ = e[3], e[4], e[5]
                        wox, woy, woz = e[6], e[7], e[8]
                        go_on = True
                        log = True
                        offx, offy = np.nan, np.nan
                        if kind == K_TABLE:
                            vn = e[5]
                            ee = min(max(e0 - e1 * abs(vn), 0.0), 1.0)
                            sx_ = e[3] - r * e[7]
                            sy_ = e[4] + r * e[6]
                            slip = np.hypot(sx_, sy_)
                            alpha = min(ROLLING_ALPHA, mu * (1 + ee) * abs(vn) / slip) if slip > 0 else 0.0
                            ox_, oy_, oz_ = e[3] - alpha * sx_, e[4] - alpha * sy_, -ee * vn
                            kk = SPIN_GAIN * alpha / r
                            wox, woy = e[6] - kk * sy_, e[7] + kk * sx_
                            if oz_ < REST_SPEED:
                                st[l] = S_REST
                                go_on = False
                        elif kind == K_RACKET:
                            since_e = since + h_e
                            res = _racket_one(e[0], e[1], e[2], e[3], e[4], e[5], e[6], e[7], e[8], pad_R[j],
                                              pad_c[j, 0] + pad_u[j, 0] * since_e, pad_c[j, 1] + pad_u[j, 1] * since_e,
                                              pad_c[j, 2] + pad_u[j, 2] * since_e, pad_u[j, 0], pad_u[j, 1],
                                              pad_u[j, 2], pad_o[j, 0], pad_o[j, 1], pad_o[j, 2], r, paddle_radius,
                                              rubber, re0, re1, grip_alpha, mirror_e)
                            log = res[0]
                            ox_, oy_, oz_, wox, woy, woz = res[1], res[2], res[3], res[4], res[5], res[6]
                            offx, offy = 1000.0 * res[7], 1000.0 * res[8]
                        else:
                            st[l] = S_NET if kind == K_NET else (S_FLOOR if kind == K_FLOOR else
                                                                 (S_OUT if kind == K_OUT else S_PLANE))
                            go_on = False
                        if log:
                            if count >= cap:
                                return -1
                            ev_ball[count], ev_kind[count], ev_t[count] = i, kind, t_e
                            ev_p[count, 0], ev_p[count, 1], ev_p[count, 2] = e[0], e[1], e[2]
                            ev_vin[count, 0], ev_vin[count, 1], ev_vin[count, 2] = e[3], e[4], e[5]
                            ev_vout[count, 0], ev_vout[count, 1], ev_vout[count, 2] = ox_, oy_, oz_
                            ev_wout[count, 0], ev_wout[count, 1], ev_wout[count, 2] = wox, woy, woz
                            ev_off[count, 0], ev_off[count, 1] = offx, offy
                            count += 1
                        cur = (e[0], e[1], e[2], ox_, oy_, oz_, wox, woy, woz)
                        if not go_on:
                            resolved = True
                            break
                        remaining -= h_e
                        elapsed += h_e
                    if not resolved:  # too many events in one step (trapped against a surface): it stops
                        st[l] = S_REST
                else:
                    cur = q
                for c in range(9):
                    S[c, l] = cur[c]
            if record_every > 0 and (step + 1) % record_every == 0:
                _record(rec_p, rec_v, (step + 1) // record_every, i0, lanes, S)
        for l in range(lanes):
            i = i0 + l
            P[i, 0], P[i, 1], P[i, 2], V[i, 0], V[i, 1], V[i, 2], W[i, 0], W[i, 1], W[i, 2] = \
                S[0, l], S[1, l], S[2, l], S[3, l], S[4, l], S[5, l], S[6, l], S[7, l], S[8, l]
            status[i] = st[l]
    return count
