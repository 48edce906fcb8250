"""Locating events inside a step: where a ball's path within one step crosses an event surface.

Every surface is a plane g(s) = a . p(s) - b - beta s (beta: the plane's own speed along a), positive
on the side the ball comes from. A step from (P0, V0) to (P1, V1) over h seconds crosses it when
g0 > 0 >= g1; the crossing is the root of g on the step's cubic Hermite interpolant (positions and
velocities at both ends), whose position error is O(h^4 |p''''|): ~1e-13 m at 1 ms.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from spikepingpong import constants as C
from spikepingpong.physics.contact import PaddleState
from spikepingpong.physics.params import PhysicsParams

# Newton from the secant guess: over 1 ms the cubic is nearly linear. The guess is off by ~1e-3 of
# the step, and each iteration maps an error e to ~3e-3 e^2 (|g''| h / 2|g'|): two reach 1e-19.
_NEWTON_ITERATIONS = 2
BOUNDS = (3.0, 4.0, 4.0)  # m: |x|, |y| and z beyond which a ball has left the play area


class EventKind(IntEnum):
    TABLE = 1
    NET = 2
    FLOOR = 3
    OUT = 4
    RACKET = 5
    PLANE = 6


def hermite_root(g0: np.ndarray, g1: np.ndarray, d0: np.ndarray, d1: np.ndarray, h: np.ndarray) -> np.ndarray:
    """tau in [0, 1] where the cubic Hermite of g (g0 > 0 >= g1; slopes d0, d1 per second) is 0.

    Safeguarded Newton from the secant guess, kept inside the shrinking bracket (n,) arrays.
    """
    lo = np.zeros_like(g0)
    hi = np.ones_like(g0)
    m0, m1 = d0 * h, d1 * h
    tau = np.clip(g0 / (g0 - g1), 0.0, 1.0)
    for _ in range(_NEWTON_ITERATIONS):
        t2 = tau * tau
        t3 = t2 * tau
        f = (2 * t3 - 3 * t2 + 1) * g0 + (t3 - 2 * t2 + tau) * m0 + (3 * t2 - 2 * t3) * g1 + (t3 - t2) * m1
        df = 6 * (t2 - tau) * (g0 - g1) + (3 * t2 - 4 * tau + 1) * m0 + (3 * t2 - 2 * tau) * m1
        above = f > 0
        lo = np.where(above, tau, lo)
        hi = np.where(above, hi, tau)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = tau - f / df
        bad = ~np.isfinite(newton) | (newton < lo) | (newton > hi)
        tau = np.where(bad, 0.5 * (lo + hi), newton)
    return tau


def hermite_point(P0: np.ndarray, V0: np.ndarray, P1: np.ndarray, V1: np.ndarray, tau: np.ndarray,
                  h: np.ndarray) -> np.ndarray:
    """Position (3, n) on the step's cubic Hermite at fraction tau (n,) of a step of h (n,) s."""
    t2 = tau * tau
    t3 = t2 * tau
    return ((2 * t3 - 3 * t2 + 1) * P0 + (t3 - 2 * t2 + tau) * h * V0 + (3 * t2 - 2 * t3) * P1
            + (t3 - t2) * h * V1)


class Crossings:
    """The earliest valid event of each of n balls within one (sub)step, over every surface offered."""

    def __init__(self, P0: np.ndarray, V0: np.ndarray, P1: np.ndarray, V1: np.ndarray, h: np.ndarray):
        self.P0, self.V0, self.P1, self.V1, self.h = P0, V0, P1, V1, h
        n = P0.shape[1]
        self.tau = np.full(n, np.inf)
        self.kind = np.zeros(n, np.int8)

    def offer(self, kind: EventKind, g0: np.ndarray, g1: np.ndarray, d0: np.ndarray, d1: np.ndarray,
              valid_at=None) -> None:
        """Consider surface `kind`; valid_at(q (3, m), idx (m,), tau (m,)) -> (m,) bool keeps only the
        crossings at points q (of balls idx, at fraction tau of their step) where the surface exists."""
        cand = (g0 > 0) & (g1 <= 0)
        if not cand.any():
            return
        idx = np.flatnonzero(cand)
        tau = hermite_root(g0[idx], g1[idx], d0[idx], d1[idx], self.h[idx])
        if valid_at is not None:
            q = hermite_point(self.P0[:, idx], self.V0[:, idx], self.P1[:, idx], self.V1[:, idx], tau,
                              self.h[idx])
            ok = valid_at(q, idx, tau)
            idx, tau = idx[ok], tau[ok]
        better = tau < self.tau[idx]
        self.tau[idx[better]] = tau[better]
        self.kind[idx[better]] = kind


def quick_candidates(P0: np.ndarray, P1: np.ndarray, r: float, stop_y, has_paddle: bool) -> np.ndarray:
    """A cheap superset (n,) bool of the balls whose step may cross any event surface."""
    z1 = P1[2]
    cand = (z1 <= r) & (P0[2] > r)
    cand |= z1 <= C.FLOOR_Z + r
    cand |= (P0[1] * P1[1] <= 0) & (np.minimum(P0[2], P1[2]) < C.NET_HEIGHT + r + 0.01)  # at the net, low
    cand |= (np.abs(P1[0]) >= BOUNDS[0]) | (np.abs(P1[1]) >= BOUNDS[1]) | (z1 >= BOUNDS[2])
    if stop_y is not None:
        cand |= (P0[1] - stop_y) * (P1[1] - stop_y) <= 0
    if has_paddle:
        cand[:] = True
    return cand


def find_events(P0: np.ndarray, V0: np.ndarray, P1: np.ndarray, V1: np.ndarray, h: np.ndarray,
                params: PhysicsParams, paddle: PaddleState | None, stop_y: np.ndarray | None,
                stop_dir: np.ndarray | None) -> Crossings:
    """The earliest event of each ball between (P0, V0) and (P1, V1), which lie h (n,) s apart.

    The paddle, if given, is (n,) paddles at the step's start, moving with their velocity.
    """
    r = params.ball_radius
    cr = Crossings(P0, V0, P1, V1, h)

    def over_table(q: np.ndarray, *_) -> np.ndarray:
        return (np.abs(q[0]) <= C.HALF_WIDTH) & (np.abs(q[1]) <= C.HALF_LENGTH)

    def under_net(q: np.ndarray, *_) -> np.ndarray:
        return (np.abs(q[0]) <= C.NET_HALF_LENGTH) & (q[2] > 0) & (q[2] < C.NET_HEIGHT + r)

    cr.offer(EventKind.TABLE, P0[2] - r, P1[2] - r, V0[2], V1[2], over_table)
    fz = C.FLOOR_Z + r
    cr.offer(EventKind.FLOOR, P0[2] - fz, P1[2] - fz, V0[2], V1[2])
    side = np.sign(P0[1])
    cr.offer(EventKind.NET, side * P0[1], side * P1[1], side * V0[1], side * V1[1], under_net)
    for axis in (0, 1):
        bound = BOUNDS[axis]
        for s in (1.0, -1.0):
            cr.offer(EventKind.OUT, bound - s * P0[axis], bound - s * P1[axis], -s * V0[axis], -s * V1[axis])
    cr.offer(EventKind.OUT, BOUNDS[2] - P0[2], BOUNDS[2] - P1[2], -V0[2], -V1[2])
    if stop_y is not None and stop_dir is not None:
        # positive before the plane, for balls travelling in stop_dir (+1 or -1 along y)
        cr.offer(EventKind.PLANE, stop_dir * (stop_y - P0[1]), stop_dir * (stop_y - P1[1]),
                 -stop_dir * V0[1], -stop_dir * V1[1])
    if paddle is not None:
        n = P0.shape[1]  # one paddle shared by every ball, or one each
        nrm = np.broadcast_to(paddle.normal, (n, 3)).T
        c0 = np.broadcast_to(paddle.centre, (n, 3)).T
        vel = np.broadcast_to(paddle.velocity, (n, 3)).T
        g0 = (nrm * (P0 - c0)).sum(0) - r
        g1 = (nrm * (P1 - c0 - vel * h)).sum(0) - r

        def on_blade(q: np.ndarray, i: np.ndarray, tau: np.ndarray) -> np.ndarray:
            # the plane is a disc: a ball whose contact point passes outside it flies on past the paddle
            off = q - r * nrm[:, i] - (c0[:, i] + vel[:, i] * (tau * h[i]))
            off -= (off * nrm[:, i]).sum(0) * nrm[:, i]
            return (off * off).sum(0) <= params.paddle_radius ** 2

        cr.offer(EventKind.RACKET, g0, g1, (nrm * (V0 - vel)).sum(0), (nrm * (V1 - vel)).sum(0), on_blade)
    return cr
