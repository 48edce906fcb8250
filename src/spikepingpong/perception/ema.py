"""The paper's EMA filter for the ball's 3-D position (DESIGN §6).

Per camera frame: a ballistic prediction step from the last filtered state, then an exponential
moving average with the measurement, alpha = 0.15 / 0.15 / 0.25 on x / y / z (the measurement's
weight). The velocity comes from the last 10 measurements (a line in x and y; in z the drag-free
parabola with known g): fitted to the filtered positions instead, it feeds back on itself through
the prediction step and rings (overshooting the true speed by 25 % on a clean flight). The filter
resets after a gap of more than 1 s. The ascending phase: after a
table rebound the history before it no longer lies on one parabola, so a detected rebound (the
prediction falling through the table while the measurement stays above it, or the filtered height
turning upwards near the table) clears the history, and until 3 post-rebound points exist the
velocity's z comes from the rebound (v_z,out = -e v_z,in) rather than the fit.

Where the paper is silent (how the history is fitted, how the rebound is detected) this is our
reading; every rule is in this file.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C

ALPHA = np.array([0.15, 0.15, 0.25])  # measurement weights x, y, z (paper)
HISTORY = 10  # frames (paper)
RESET_GAP = 1.0  # s (paper)
# A context may space its K rows `stride` accepted states apart (IMPACT's `stride`, beyond the paper, which
# does not say how far apart its K states are): at 60 Hz, K = 10 consecutive states span 0.15 s, too short to
# show the spin (shared notes: a 0.15 s look leaves it unobservable) and, late in the flight, the bounce.
MAX_STRIDE = 8
TRAIL = 1 + (HISTORY - 1) * MAX_STRIDE  # accepted states a controller keeps for a strided context


def context_rows(n: int, k: int = HISTORY, stride: int = 1) -> np.ndarray:
    """Indices, oldest first, into n states (oldest first) of a context of at most k rows `stride` states
    apart that ends at the newest: n - 1, n - 1 - stride, ... (the same rule in training and deployment)."""
    if stride < 1 or k < 1:
        raise ValueError(f"context_rows: expected k >= 1 and stride >= 1, got k {k}, stride {stride}")
    return np.arange(n - 1, -1, -stride)[:k][::-1]


@dataclass(frozen=True)
class FilterState:
    """A filtered ball state at time t: p (3,) m, v (3,) m/s; w (3,) rad/s if the filter estimates spin."""

    t: float
    p: np.ndarray
    v: np.ndarray
    w: np.ndarray | None = None


class EmaFilter:
    def __init__(self, alpha: np.ndarray = ALPHA, history: int = HISTORY, reset_gap: float = RESET_GAP,
                 restitution: float = 0.91, gravity: float = C.GRAVITY):
        self.alpha = np.asarray(alpha, float)
        self.accepted = False  # whether the last update took its measurement
        self.history_len = history
        self.reset_gap = reset_gap
        self.e = restitution
        self.g = gravity
        self.reset()

    def reset(self) -> None:
        self._hist: deque[tuple[float, np.ndarray]] = deque(maxlen=self.history_len)
        self.state: FilterState | None = None
        self._since_rebound = 0
        self._vz_rebound: float | None = None

    def update(self, t: float, p_meas: np.ndarray) -> FilterState | None:
        """Take a measurement (3,) m taken at time t (s). Stale or non-finite ones are ignored;
        `accepted` says whether this one was taken."""
        self.accepted = False
        p_meas = np.asarray(p_meas, float)
        if p_meas.shape != (3,) or not np.all(np.isfinite(p_meas)) or not np.isfinite(t):
            return self.state
        s = self.state
        if s is not None and t <= s.t:
            return s  # a frame from the past (or a repeat): the rule is to ignore it
        if s is None or t - s.t > self.reset_gap:
            self.reset()
            self._hist.append((t, p_meas))
            self.state = FilterState(t, p_meas, np.zeros(3))
            self.accepted = True
            return self.state
        dt = t - s.t
        g = np.array([0.0, 0.0, -self.g])
        p_pred = s.p + s.v * dt + 0.5 * g * dt * dt
        vz_in = s.v[2] - self.g * dt
        rebound = False
        if len(self._hist) >= 3 and (
            (p_pred[2] < C.BALL_RADIUS <= p_meas[2] and vz_in < 0)
            or (s.v[2] < 0 and p_meas[2] > s.p[2] and s.p[2] < 3 * C.BALL_RADIUS)
        ):
            rebound = True
        p_new = self.alpha * p_meas + (1.0 - self.alpha) * p_pred
        if rebound:
            self._hist.clear()
            self._since_rebound = 0
            self._vz_rebound = -self.e * vz_in
        self._hist.append((t, p_meas))
        self._since_rebound += 1
        v = self._velocity(t, s.v, dt)
        self.state = FilterState(t, p_new, v)
        self.accepted = True
        return self.state

    def _velocity(self, t: float, v_prev: np.ndarray, dt: float) -> np.ndarray:
        if len(self._hist) < 2:
            v = v_prev.copy()
            v[2] = self._vz_rebound if self._vz_rebound is not None else v_prev[2] - self.g * dt
            return v
        ts = np.array([h[0] for h in self._hist]) - t
        ps = np.array([h[1] for h in self._hist])
        A = np.stack((np.ones_like(ts), ts), axis=1)
        v = np.empty(3)
        v[:2] = np.linalg.lstsq(A, ps[:, :2], rcond=None)[0][1]
        # z on the drag-free parabola with known g: z + g tau^2 / 2 is linear in tau
        v[2] = np.linalg.lstsq(A, ps[:, 2] + 0.5 * self.g * ts * ts, rcond=None)[0][1]
        if self._vz_rebound is not None and self._since_rebound < 3:
            v[2] = self._vz_rebound - self.g * (t - self._hist[0][0])
        return v
