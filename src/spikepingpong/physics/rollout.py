"""Vectorised ball rollout over a 1 ms grid, with events located inside the step.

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

from spikepingpong.physics.contact import PaddleState, racket_contact, table_bounce
from spikepingpong.physics.events import EventKind, find_events, quick_candidates
from spikepingpong.physics.flight import Integrator, rk4_step
from spikepingpong.physics.params import PhysicsParams

DT = 1e-3  # s, the physics step (DESIGN §4)
REST_SPEED = 0.05  # m/s: a bounce leaving slower than this ends the flight (the ball would roll)
_MAX_EVENTS_PER_STEP = 4


class Status(IntEnum):
    FLYING = 0
    NET = 1  # stopped by the net: a fault
    FLOOR = 2
    OUT = 3  # left the bounds box
    PLANE = 4  # reached the stop plane
    REST = 5  # bounced too slowly to fly on


_TERMINAL = {
    EventKind.NET: Status.NET,
    EventKind.FLOOR: Status.FLOOR,
    EventKind.OUT: Status.OUT,
    EventKind.PLANE: Status.PLANE,
}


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
            if not np.all(np.isfinite(a)):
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


class _Log:
    """Collects event rows; `ids` maps a block's local ball numbers to the caller's."""

    def __init__(self) -> None:
        self.parts: list[Events] = []

    def add(self, ball, kind, t, p, v_in, v_out, w_out, offset_mm=None) -> None:
        if offset_mm is None:
            offset_mm = np.full((ball.size, 2), np.nan)
        self.parts.append(Events(ball, np.full(ball.size, kind, np.int8), t, p, v_in, v_out, w_out, offset_mm))


def _resolve(Pc, Vc, Wc, step_end, h, t_start, params, paddle, stop_y, stop_dir, status, idx, ids, log):
    """Advance the balls `idx` (whose step may hold events) by h from t_start, starting at (Pc, Vc, Wc).

    step_end: their (P, V, W) after a plain step of h. Returns their (3, n) state at the step's end;
    status (N,) is set for terminal events.
    """
    outP, outV, outW = Pc.copy(), Vc.copy(), Wc.copy()
    where = np.arange(idx.size)  # columns of out* still being advanced
    remaining = np.full(idx.size, h)
    elapsed = np.zeros(idx.size)
    for _ in range(_MAX_EVENTS_PER_STEP):
        pad = None
        if paddle is not None:  # the paddles where they are now, `elapsed` into the step
            p0 = paddle.take(idx)
            pad = PaddleState(p0.centre + p0.velocity * elapsed[:, None], p0.rotation, p0.velocity, p0.omega)
        P1, V1, W1 = step_end if step_end is not None else rk4_step(Pc, Vc, Wc, remaining, params)
        sy = stop_y[idx] if stop_y is not None else None
        sd = stop_dir[idx] if stop_dir is not None else None
        if step_end is None and not quick_candidates(Pc, P1, params.ball_radius, sy, pad is not None).any():
            outP[:, where], outV[:, where], outW[:, where] = P1, V1, W1  # the rest of the step is quiet
            return outP, outV, outW
        step_end = None
        cr = find_events(Pc, Vc, P1, V1, remaining, params, pad, sy, sd)
        ev = np.isfinite(cr.tau)
        quiet = ~ev
        outP[:, where[quiet]], outV[:, where[quiet]], outW[:, where[quiet]] = P1[:, quiet], V1[:, quiet], W1[:, quiet]
        if not ev.any():
            return outP, outV, outW
        # integrate the balls with an event to exactly the crossing
        k = np.flatnonzero(ev)
        h_e = cr.tau[k] * remaining[k]
        Pe, Ve, We = rk4_step(Pc[:, k], Vc[:, k], Wc[:, k], h_e, params)
        t_e = t_start + elapsed[k] + h_e
        kinds = cr.kind[k]
        gid = ids[idx[k]]
        Vo, Wo = Ve.copy(), We.copy()
        go_on = np.ones(k.size, bool)
        table = kinds == EventKind.TABLE
        if table.any():
            v_out, w_out = table_bounce(Ve[:, table].T, We[:, table].T, params)
            Vo[:, table], Wo[:, table] = v_out.T, w_out.T
            slow = v_out[:, 2] < REST_SPEED
            status[idx[k[table][slow]]] = Status.REST
            go_on[np.flatnonzero(table)[slow]] = False
            log.add(gid[table], EventKind.TABLE, t_e[table], Pe[:, table].T, Ve[:, table].T, v_out, w_out)
        racket = kinds == EventKind.RACKET
        if racket.any() and pad is not None:
            here = pad.take(k[racket])
            here = PaddleState(here.centre + here.velocity * h_e[racket, None], here.rotation, here.velocity,
                               here.omega)
            res = racket_contact(Pe[:, racket].T, Ve[:, racket].T, We[:, racket].T, here, params)
            Vo[:, racket], Wo[:, racket] = res.v.T, res.w.T
            hit = res.hit
            log.add(gid[racket][hit], EventKind.RACKET, t_e[racket][hit], Pe[:, racket].T[hit],
                    Ve[:, racket].T[hit], res.v[hit], res.w[hit], res.offset_mm[hit])
        for kind, final in _TERMINAL.items():
            sel = kinds == kind
            if sel.any():
                status[idx[k[sel]]] = final
                go_on[sel] = False
                log.add(gid[sel], kind, t_e[sel], Pe[:, sel].T, Ve[:, sel].T, Ve[:, sel].T, We[:, sel].T)
        wk = where[k]
        outP[:, wk], outV[:, wk], outW[:, wk] = Pe, Vo, Wo
        cont = np.flatnonzero(go_on)
        if cont.size == 0:
            return outP, outV, outW
        # the rest of the step, from the event, for the balls that fly on
        Pc, Vc, Wc = Pe[:, cont], Vo[:, cont], Wo[:, cont]
        remaining = remaining[k[cont]] - h_e[cont]
        elapsed = elapsed[k[cont]] + h_e[cont]
        idx, where = idx[k[cont]], wk[cont]
    # Too many events in one step (a ball trapped against a surface): it stops where it is.
    status[idx] = Status.REST
    return outP, outV, outW


def _advance(P, V, W, out, integ, t, h, params, status, ids, log, paddle=None, stop_y=None, stop_dir=None):
    """One grid step of h seconds for the (3, n) flying balls, into the buffers `out` = (P1, V1, W1)."""
    P1, V1, W1 = out
    integ.step(P, V, W, h, P1, V1, W1)
    cand = quick_candidates(P, P1, params.ball_radius, stop_y, paddle is not None)
    if cand.any():
        c = np.flatnonzero(cand)
        rP, rV, rW = _resolve(P[:, c], V[:, c], W[:, c], (P1[:, c], V1[:, c], W1[:, c]), h, t, params, paddle,
                              stop_y, stop_dir, status, c, ids, log)
        P1[:, c], V1[:, c], W1[:, c] = rP, rV, rW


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


def simulate(state: BallState, params: PhysicsParams, duration: float, dt: float = DT, *,
             record_every: int = 0, stop_y: float | np.ndarray | None = None,
             stop_dir: float | np.ndarray = -1.0, paddle: PaddleState | None = None) -> Rollout:
    """Fly N balls for `duration` s (or until none is flying) on a grid of dt s.

    record_every > 0 records positions and velocities every that many steps. stop_y (m, scalar or
    (N,)) ends a ball's flight where it crosses y = stop_y travelling in stop_dir (-1: towards -y).
    The paddle (one, or one per ball) keeps its pose and moves with its velocity from state.t.
    """
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"dt: expected a positive step in seconds, got {dt!r}")
    if not (duration >= 0 and np.isfinite(duration)):
        raise ValueError(f"duration: expected a non-negative time in seconds, got {duration!r}")
    n_steps = int(round(duration / dt))
    sy, sd = _stop_arrays(stop_y, stop_dir, state.n)
    if paddle is not None and paddle.centre.shape[0] not in (1, state.n):
        raise ValueError(f"paddle: expected 1 or {state.n} paddles, got {paddle.centre.shape[0]}")
    P, V, W = state.p.T.copy(), state.v.T.copy(), state.w.T.copy()
    status = state.status.copy()
    n_rec = n_steps // record_every + 1 if record_every else 0
    rec_p = np.empty((n_rec, state.n, 3))
    rec_v = np.empty((n_rec, state.n, 3))
    log = _Log()
    cols = np.arange(state.n)
    _fly_block(P, V, W, status, cols, state.t, params, n_steps, dt, record_every, rec_p, rec_v,
               paddle, sy, sd, log)
    final = BallState(P.T.copy(), V.T.copy(), W.T.copy(), state.t + n_steps * dt, status)
    events = Events.concat(log.parts)
    if not record_every:
        return Rollout(final, events)
    times = state.t + np.arange(n_rec) * record_every * dt
    return Rollout(final, events, times, rec_p, rec_v)


def _fly_block(P, V, W, status, cols, t0, params, n_steps, dt, record_every, rec_p, rec_v, paddle, sy, sd,
               log) -> None:
    """Fly the balls `cols` of the full (3, N) arrays, in place; the flying ones are kept compact."""
    ids = cols[status[cols] == Status.FLYING]
    sub = np.isin(cols, ids)
    pad = paddle.take(np.flatnonzero(sub)) if paddle is not None else None
    sy = sy[sub] if sy is not None else None
    sd = sd[sub] if sd is not None else None
    if record_every:
        rec_p[0, cols], rec_v[0, cols] = P[:, cols].T, V[:, cols].T
    cur = (P[:, ids], V[:, ids], W[:, ids])
    nxt = tuple(np.empty_like(a) for a in cur)
    integ = Integrator(ids.size, params)
    st = np.zeros(ids.size, np.int8)
    for i in range(n_steps):
        if ids.size:
            t = t0 + i * dt
            here = None
            if pad is not None:
                here = PaddleState(pad.centre + pad.velocity * (t - t0), pad.rotation, pad.velocity, pad.omega)
            _advance(*cur, nxt, integ, t, dt, params, st, ids, log, here, sy, sd)
            cur, nxt = nxt, cur
            done = st != Status.FLYING
            if done.any():
                gone, keep = ids[done], ~done
                P[:, gone], V[:, gone], W[:, gone] = (a[:, done] for a in cur)
                status[gone] = st[done]
                cur = tuple(a[:, keep] for a in cur)
                nxt = tuple(np.empty_like(a) for a in cur)
                ids, st = ids[keep], st[keep]
                integ = Integrator(ids.size, params)
                if pad is not None and pad.centre.shape[0] > 1:
                    pad = pad.take(np.flatnonzero(keep))
                if sy is not None and sd is not None:
                    sy, sd = sy[keep], sd[keep]
        if record_every and (i + 1) % record_every == 0:
            P[:, ids], V[:, ids], W[:, ids] = cur
            j = (i + 1) // record_every
            rec_p[j, cols], rec_v[j, cols] = P[:, cols].T, V[:, cols].T
    P[:, ids], V[:, ids], W[:, ids] = cur


def step(state: BallState, params: PhysicsParams, dt: float = DT, paddle: PaddleState | None = None,
         ) -> tuple[BallState, Events]:
    """One grid step: ``step(state, params) -> (state, events)``, a pure function of its inputs."""
    r = simulate(state, params, dt, dt, paddle=paddle)
    return r.final, r.events
