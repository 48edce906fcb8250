"""The ball rollout over a 1 ms grid, with events located inside the step (compiled: kernel.py).

When a step crosses an event surface (events.py), the ball is integrated from the step's start to
exactly the crossing, the event is applied, and the rest of the step is integrated from there: every
ball stays on the common grid, and nothing is located by overshooting.

Events: table bounce (centre over the table), net (a fault: the ball stops there), floor, leaving
the bounds box, the racket (when a paddle is given), and an optional stop plane y = y_stop (terminal;
used to read where a ball crosses the hitting plane or a validation plane).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from spikepingpong.physics.contact import PaddleState
from spikepingpong.physics.events import EventKind  # noqa: F401  (re-exported)
from spikepingpong.physics.flight import kernel_constants
from spikepingpong.physics.kernel import REST_SPEED, fly_kernel
from spikepingpong.physics.params import PhysicsParams

DT = 1e-3  # s, the physics step (DESIGN §4)
__all__ = ["DT", "REST_SPEED", "BallState", "Events", "Rollout", "Status", "simulate", "step"]


class Status(IntEnum):
    FLYING = 0
    NET = 1  # stopped by the net: a fault
    FLOOR = 2
    OUT = 3  # left the bounds box
    PLANE = 4  # reached the stop plane
    REST = 5  # bounced too slowly to fly on


@dataclass(frozen=True)
class BallState:
    """N balls at one time t (s). p, v, w: (N, 3) m, m/s, rad/s in the world frame; status: (N,) int8."""

    p: np.ndarray
    v: np.ndarray
    w: np.ndarray
    t: float = 0.0
    status: np.ndarray = field(default=None)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        for name in ("p", "v", "w"):
            a = np.array(getattr(self, name), dtype=float)
            if a.ndim == 1:
                a = a[None, :]
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"BallState.{name}: expected shape (N, 3), got {a.shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"BallState.{name}: expected finite values, got NaN or inf")
            object.__setattr__(self, name, a)
        if not (self.p.shape == self.v.shape == self.w.shape):
            raise ValueError(f"BallState: p, v, w shapes differ: {self.p.shape}, {self.v.shape}, {self.w.shape}")
        status = np.zeros(self.n, np.int8) if self.status is None else np.array(self.status, np.int8)
        if status.shape != (self.n,):
            raise ValueError(f"BallState.status: expected shape ({self.n},), got {status.shape}")
        object.__setattr__(self, "status", status)

    @property
    def n(self) -> int:
        return int(self.p.shape[0])

    @property
    def flying(self) -> np.ndarray:
        return self.status == Status.FLYING


_EVENT_FIELDS = ("ball", "kind", "t", "p", "v_in", "v_out", "w_out", "offset_mm")


@dataclass(frozen=True)
class Events:
    """Events of a rollout, one row each. ball: (K,) index; kind: (K,) EventKind; t: (K,) s;
    p: (K, 3) m at the event; v_in, v_out: (K, 3) m/s; w_out: (K, 3) rad/s; offset_mm: (K, 2),
    the racket contact offset in paddle coordinates (NaN for other kinds)."""

    ball: np.ndarray
    kind: np.ndarray
    t: np.ndarray
    p: np.ndarray
    v_in: np.ndarray
    v_out: np.ndarray
    w_out: np.ndarray
    offset_mm: np.ndarray

    @staticmethod
    def concat(parts: list[Events]) -> Events:
        if not parts:
            z3 = np.zeros((0, 3))
            return Events(np.zeros(0, int), np.zeros(0, np.int8), np.zeros(0), z3, z3, z3, z3, np.zeros((0, 2)))
        return Events(*(np.concatenate([getattr(e, f) for e in parts]) for f in _EVENT_FIELDS))

    def of(self, kind: EventKind) -> Events:
        keep = self.kind == kind
        return Events(*(getattr(self, f)[keep] for f in _EVENT_FIELDS))

    def first_after(self, t: float, kinds) -> int | None:
        """The row of the earliest event of one of `kinds` strictly after time t (s), the first stored on a tie;
        None if there is none."""
        rows = np.flatnonzero((self.t > t) & np.isin(self.kind, np.asarray(kinds, self.kind.dtype)))
        return int(rows[np.argsort(self.t[rows], kind="stable")[0]]) if rows.size else None

    def first(self, kind: EventKind, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(has (n,) bool, t (n,) s, p (n, 3) m): each ball's first event of `kind`, NaN where none."""
        sel = self.of(kind)
        has = np.zeros(n, bool)
        t = np.full(n, np.nan)
        p = np.full((n, 3), np.nan)
        order = np.lexsort((sel.t, sel.ball))
        balls = sel.ball[order]
        firsts = order[np.r_[True, balls[1:] != balls[:-1]]] if balls.size else order
        has[sel.ball[firsts]] = True
        t[sel.ball[firsts]] = sel.t[firsts]
        p[sel.ball[firsts]] = sel.p[firsts]
        return has, t, p

    def count(self, kind: EventKind, n: int) -> np.ndarray:
        """(n,) int: how many events of `kind` each ball had."""
        return np.bincount(self.of(kind).ball, minlength=n)


@dataclass(frozen=True)
class Rollout:
    """The result of ``simulate``: the final state, its events, and (if recorded) the path.

    times: (T,) s; positions, velocities: (T, N, 3), sampled on the grid every `record_every` steps
    (terminal balls keep their final value)."""

    final: BallState
    events: Events
    times: np.ndarray | None = None
    positions: np.ndarray | None = None
    velocities: np.ndarray | None = None


def _stop_arrays(stop_y, stop_dir, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    if stop_y is None:
        return None, None
    sy = np.broadcast_to(np.asarray(stop_y, float), (n,)).copy()
    sd = np.broadcast_to(np.asarray(stop_dir, float), (n,)).copy()
    if not np.all(np.isin(sd, (-1.0, 1.0))):
        raise ValueError(f"stop_dir: expected -1 or +1 (direction of travel along y), got {stop_dir!r}")
    return sy, sd


def _as_shape(a, shape: tuple[int, ...]) -> np.ndarray:
    """a as a C-contiguous float64 array of `shape`, broadcast only where it is not that shape already
    (np.broadcast_to costs more than the 1 ms flight the world asks for during a swing)."""
    a = np.asarray(a, np.float64)
    if a.shape != shape:
        a = np.broadcast_to(a, shape)
    return np.ascontiguousarray(a)


def simulate(state: BallState, params: PhysicsParams, duration: float, dt: float = DT, *,
             record_every: int = 0, stop_y: float | np.ndarray | None = None,
             stop_dir: float | np.ndarray = -1.0, paddle: PaddleState | None = None) -> Rollout:
    """Fly N balls for `duration` s (or until none is flying) on a grid of dt s.

    record_every > 0 records positions and velocities every that many steps. stop_y (m, scalar or
    (N,)) ends a ball's flight where it crosses y = stop_y travelling in stop_dir (-1: towards -y).
    The paddle (one, or one per ball) keeps its pose and moves with its velocity from state.t.
    Compiled (`kernel.fly_kernel`): balls in vectorised lock-step groups, each with its own events.
    """
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"dt: expected a positive step in seconds, got {dt!r}")
    if not (duration >= 0 and np.isfinite(duration)):
        raise ValueError(f"duration: expected a non-negative time in seconds, got {duration!r}")
    n_steps = int(round(duration / dt))
    n = state.n
    sy, sd = _stop_arrays(stop_y, stop_dir, n)
    if paddle is not None and paddle.centre.shape[0] not in (1, n):
        raise ValueError(f"paddle: expected 1 or {n} paddles, got {paddle.centre.shape[0]}")
    P, V, W = (np.ascontiguousarray(a, np.float64) for a in (state.p, state.v, state.w))
    status = np.ascontiguousarray(state.status, np.int8)
    n_rec = n_steps // record_every + 1 if record_every else 0
    rec_p = np.empty((n_rec, n, 3))
    rec_v = np.empty((n_rec, n, 3))
    if paddle is not None:
        m = paddle.centre.shape[0]
        pad = [_as_shape(a, shape) for a, shape in (
            (paddle.centre, (m, 3)), (paddle.rotation, (m, 3, 3)), (paddle.velocity, (m, 3)), (paddle.omega, (m, 3)))]
    else:
        pad = [np.zeros((1, 3)), np.eye(3)[None].copy(), np.zeros((1, 3)), np.zeros((1, 3))]
    k = np.array(kernel_constants(params), np.float64)
    racket = (params.racket_model == "rubber", float(params.racket_restitution_0),
              float(params.racket_restitution_slope), float(params.racket_grip / params.ball_mass),
              float(params.mirror_restitution))
    cap = 4 * n + 16  # events; four times the room (and the flight rerun from the start) if they do not fit
    while True:
        Pw, Vw, Ww, stw = P.copy(), V.copy(), W.copy(), status.copy()
        ev = (np.empty(cap, np.int64), np.empty(cap, np.int8), np.empty(cap), np.empty((cap, 3)),
              np.empty((cap, 3)), np.empty((cap, 3)), np.empty((cap, 3)), np.empty((cap, 2)))
        count = fly_kernel(Pw, Vw, Ww, stw, float(state.t), float(dt), n_steps, int(record_every), rec_p, rec_v, k,
                           sy is not None, sy if sy is not None else np.zeros(1),
                           sd if sd is not None else np.zeros(1), paddle is not None, *pad,
                           float(params.ball_radius), float(params.table_restitution),
                           float(params.table_restitution_slope), float(params.table_friction),
                           float(params.paddle_radius), *racket, *ev)
        if count >= 0:
            break
        cap *= 4
    # in time order (a ball's own events stay in the order they happened)
    order = np.lexsort((np.arange(count), ev[0][:count], ev[2][:count]))
    events = Events(*(a[:count][order] for a in ev))
    final = BallState(Pw, Vw, Ww, state.t + n_steps * dt, stw)
    if not record_every:
        return Rollout(final, events)
    times = state.t + np.arange(n_rec) * record_every * dt
    return Rollout(final, events, times, rec_p, rec_v)


def step(state: BallState, params: PhysicsParams, dt: float = DT, paddle: PaddleState | None = None,
         ) -> tuple[BallState, Events]:
    """One grid step: ``step(state, params) -> (state, events)``, a pure function of its inputs."""
    r = simulate(state, params, dt, dt, paddle=paddle)
    return r.final, r.events
