"""Action chunks: the baselines' (ACT, Diffusion Policy) native action, a stroke as joint targets over time.

A chunk is `CHUNK_ROWS` joint commands (rows, 6) rad, one every `CHUNK_DT_S` from the exposure time of
the frame the decision was made on: 56 rows 16 ms apart (4 EGM cycles) cover 0.88 s, longer than the
longest time from the first hittable frame to the contact in the demonstrations (0.34-0.82 s; System
1's first prediction puts it 0.28-0.55 s away: it is drag-free and early) and the start of the
follow-through. The demonstrations' chunks are the commands the arm was sent after that decision
(`sample_chunk` of the recorded 250 Hz `action` stream, the command of each EGM cycle at that cycle's
time); at deployment `ChunkPlan` plays a predicted chunk back as the controller's command stream: a
cubic Hermite curve through the rows with Catmull-Rom tangents (one-sided at the ends), held at the
first row before it and at the last after it. Every command it gives passes the safety layer like any
other.
"""

from __future__ import annotations

import numpy as np

CHUNK_DT_S = 0.016  # s between rows: 4 EGM cycles
CHUNK_ROWS = 56  # rows: 0.88 s (a multiple of 4, as the diffusion U-Net's two halvings need)


def sample_chunk(t: np.ndarray, q: np.ndarray, t0: float, dt: float = CHUNK_DT_S, rows: int = CHUNK_ROWS
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(chunk (rows, 6), pad (rows,) bool) of a recorded command stream q (T, 6) at times t (T,) s: linear
    interpolation at t0 + j dt; rows past the recording's end are held at its last command and marked pad."""
    t, q = np.asarray(t, float), np.asarray(q, float)
    if t.ndim != 1 or q.shape != (len(t), 6) or len(t) < 2:
        raise ValueError(f"expected times (T,) and joint commands (T, 6) with T >= 2, got {t.shape} and {q.shape}")
    when = t0 + dt * np.arange(rows)
    out = np.stack([np.interp(when, t, q[:, a]) for a in range(6)], axis=1)
    return out, when > t[-1] + 1e-9


class ChunkPlan:
    """A chunk played back as a motion: `at(t)` gives the joint position, velocity and acceleration (6,)."""

    def __init__(self, t0: float, rows: np.ndarray, dt: float = CHUNK_DT_S, t_hit: float = np.nan):
        r = np.asarray(rows, float)
        if r.ndim != 2 or r.shape[1] != 6 or len(r) < 2:
            raise ValueError(f"chunk: expected (rows >= 2, 6) joint targets in rad, got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError("chunk: non-finite joint targets")
        if not (np.isfinite(t0) and dt > 0):
            raise ValueError(f"chunk: expected a finite start time and dt > 0, got {t0}, {dt}")
        self.t0, self.dt, self.rows = float(t0), float(dt), r
        self.t_hit = float(t_hit)  # the predictor's hit time when it was decided (the record; not used to move)
        m = np.empty_like(r)  # tangents dq/dt at the rows (Catmull-Rom inside, one-sided at the ends)
        m[1:-1] = (r[2:] - r[:-2]) / (2 * dt)
        m[0], m[-1] = (r[1] - r[0]) / dt, (r[-1] - r[-2]) / dt
        self.tangents = m

    @property
    def t_end(self) -> float:
        return self.t0 + self.dt * (len(self.rows) - 1)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if t <= self.t0:
            return self.rows[0].copy(), np.zeros(6), np.zeros(6)
        if t >= self.t_end:
            return self.rows[-1].copy(), np.zeros(6), np.zeros(6)
        x = (t - self.t0) / self.dt
        j = min(int(x), len(self.rows) - 2)
        s, h = x - j, self.dt
        p0, p1, m0, m1 = self.rows[j], self.rows[j + 1], self.tangents[j] * h, self.tangents[j + 1] * h
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        a00, a10, a01, a11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
        q = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
        qd = (d00 * p0 + d10 * m0 + d01 * p1 + d11 * m1) / h
        qdd = (a00 * p0 + a10 * m0 + a01 * p1 + a11 * m1) / h**2
        return q, qd, qdd
