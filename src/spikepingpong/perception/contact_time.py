"""When the ball met the paddle, measured from the RGB-D camera's 3-D track: the spike camera's trigger.

The racket impulse is over in about a millisecond, so the track is two straight lines in time (gravity
taken out of z; drag bends them by millimetres) with a kink at the contact: the ball arrives travelling
towards the robot (-y) and leaves with its y-velocity raised by metres a second (towards the opponent,
or at least much slower towards the robot for an edge hit). The kink is looked for frame by frame, the
earliest that passes the checks: each leg a line within `max_residual_m`, the y-velocity raised by at
least `min_dv` m/s, the legs meeting between the frames either side of the kink's frame (which is left
out of both fits: its exposure may straddle the contact) and beyond the table's end, where the paddle
is (the bounce on the table, the track's other kink, changes the y-velocity by friction alone, and
happens over the table). With 60 Hz frames (10 cm apart at 6 m/s) and millimetres of noise, the
meeting point locates the contact to about a millisecond, where a prediction made before the contact
(System 1's, drag-free) is off by 5-15 ms; its position, for the spike camera's region of interest,
is the incoming leg's there. The first kink that passes is then refined (`_split`): a kink one frame
early can pass with a slightly bent leg, and of the splits of the frames around it into two lines the
one with the least squared residual is taken.

This is the measured trigger of a spike camera whose stream the host keeps in a ring buffer: the
window around the contact is saved once the track has shown the kink, some 90-120 ms after it (four
frames after the contact, and their latency). It reads only timestamped measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit


@dataclass(frozen=True)
class ContactTime:
    t: float  # s: when the ball met the paddle (the legs' meeting point)
    p: np.ndarray  # (3,) m, world: the ball's centre then, from the incoming leg
    residual_m: float  # m: the largest distance of a fitted point from its leg's line (3-D)


@dataclass(frozen=True)
class ContactTimerConfig:
    incoming: int = 4  # measurements fitted on the incoming leg (at least 3; 3 if 4 fail)
    outgoing: int = 3  # measurements after the kink to wait for and fit (3: two would always make a line)
    min_dv: float = 2.5  # m/s: the least rise of the y-velocity that is a stroke (a bounce's friction: < 2)
    max_gap_s: float = 0.06  # s: neighbouring measurements at most this far apart (one dropped 60 Hz frame)
    max_residual_m: float = 0.02  # m: a leg that is not a line (a mis-detection in it) is not used
    beyond_y: float = -C.HALF_LENGTH  # m: the contact lies beyond the table's end (y below this)

    def __post_init__(self) -> None:
        if self.incoming < 3 or self.outgoing < 3:
            raise ValueError(f"incoming and outgoing: expected >= 3 measurements each (two always make a line), "
                             f"got {self.incoming}, {self.outgoing}")
        if not (self.min_dv > 0 and self.max_gap_s > 0 and self.max_residual_m > 0):
            raise ValueError("min_dv, max_gap_s and max_residual_m must be > 0")


def _lines(s: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(position at s = 0 (3,), velocity (3,), largest residual m, sum of squared residuals m^2) of the
    least-squares lines through p (n, 3) at times s (n,), gravity taken out of z first (NaN where the
    times do not spread: fewer than two points, or all at one time to rounding; NaN fails every check)."""
    p0, v, res = _lines_kernel(np.ascontiguousarray(s, np.float64), np.ascontiguousarray(p, np.float64), C.GRAVITY)
    return p0, v, float(res[0]), float(res[1])


@njit(cache=True)
def _lines_kernel(s, p, g):
    """`_lines`: the normal equations of a straight line per axis, in closed form about the mean time (what
    lstsq solves, to rounding, at a fraction of its cost: the timer fits two lines to every new frame)."""
    n = s.size
    p0, v, res = np.full(3, np.nan), np.full(3, np.nan), np.full(2, np.nan)
    if n < 2:
        return p0, v, res
    sm, ssq = 0.0, 0.0
    for i in range(n):
        sm += s[i]
        ssq += s[i] * s[i]
    sm /= n
    sxx = 0.0
    for i in range(n):
        sxx += (s[i] - sm) * (s[i] - sm)
    if not sxx > 1e-20 * ssq:  # (equal times leave only the mean's rounding in sxx)
        return p0, v, res
    q = np.empty((n, 3))
    for i in range(n):
        q[i, 0], q[i, 1] = p[i, 0], p[i, 1]
        q[i, 2] = p[i, 2] + 0.5 * g * s[i] * s[i]
    for k in range(3):
        qm = 0.0
        for i in range(n):
            qm += q[i, k]
        qm /= n
        sxy = 0.0
        for i in range(n):
            sxy += (s[i] - sm) * (q[i, k] - qm)
        v[k] = sxy / sxx
        p0[k] = qm - v[k] * sm
    rmax, sse = 0.0, 0.0
    for i in range(n):
        e2 = 0.0
        for k in range(3):
            e = p0[k] + s[i] * v[k] - q[i, k]
            e2 += e * e
        sse += e2
        rmax = max(rmax, np.sqrt(e2))
    res[0], res[1] = rmax, sse
    return p0, v, res


def _at(p0: np.ndarray, v: np.ndarray, s: float) -> np.ndarray:
    return p0 + v * s - np.array([0.0, 0.0, 0.5 * C.GRAVITY * s * s])


def _kink_with(t: np.ndarray, p: np.ndarray, m: int, cfg: ContactTimerConfig, n_in: int) -> ContactTime | None:
    lo, hi = m - n_in, m + 1 + cfg.outgoing
    if lo < 0 or hi > len(t):
        return None
    if np.max(np.diff(t[lo:hi])) > cfg.max_gap_s or t[m + 1] - t[m - 1] > cfg.max_gap_s:
        return None
    ref = t[m]  # times about the kink: well-conditioned fits
    p1, v1, r1, _ = _lines(t[lo:m] - ref, p[lo:m])
    p2, v2, r2, _ = _lines(t[m + 1:hi] - ref, p[m + 1:hi])
    if not (max(r1, r2) <= cfg.max_residual_m and v2[1] - v1[1] >= cfg.min_dv):  # (NaN fails too)
        return None
    s = (p2[1] - p1[1]) / (v1[1] - v2[1])  # where the legs meet along y (gravity does not act on y)
    if not (t[m - 1] < ref + s < t[m + 1]):
        return None
    pc = _at(p1, v1, s)
    if not pc[1] <= cfg.beyond_y:
        return None
    return ContactTime(float(ref + s), pc, max(r1, r2))


def _kink(t: np.ndarray, p: np.ndarray, m: int, cfg: ContactTimerConfig) -> tuple[ContactTime | None, int]:
    """(the contact with measurement m as the kink's frame or None if the checks fail there, the number
    of incoming measurements used). The incoming leg is `cfg.incoming` measurements, or 3 if that many
    fail (a table bounce just before the contact bends a long one)."""
    found = _kink_with(t, p, m, cfg, cfg.incoming)
    if found is None and cfg.incoming > 3:
        return _kink_with(t, p, m, cfg, 3), 3
    return found, cfg.incoming


SPLIT_TOLERANCE_S = 0.002  # s: a split's legs must meet between its two frames, give or take this
SPLIT_NOISE_FACTOR = 2.5  # a split's legs may stray this many times as far as the kink's own did ...
SPLIT_MIN_RESIDUAL_M = 0.006  # ... or this far (m), whichever is more


def _split(t: np.ndarray, p: np.ndarray, m: int, n_in: int, cfg: ContactTimerConfig,
           found: ContactTime) -> ContactTime:
    """Refine a kink that passed at frame m with n_in incoming measurements: of the ways to split the
    frames m - n_in .. m + outgoing + 1 (every frame in one leg or the other, at least 3 in each) into
    two legs that each pass the kink's checks (a line within 2.5 times the kink's own legs' largest
    residual or 6 mm, no gap over `max_gap_s`, the y-velocity raised by `min_dv`, meeting between the
    split's frames within `SPLIT_TOLERANCE_S`, beyond the table's end), the one with the least squared
    residual; the kink as found if none passes. The first kink that passes can be a frame early (its
    outgoing leg then holds a point from before the contact, bent by only a few mm when the stroke
    changed the velocity by a few m/s): it would be 3-15 ms early, outside the spike window. Comparing
    splits of the same frames tells the bend from the noise; a wild last frame fails every split and
    changes nothing."""
    lo, hi = m - n_in, min(len(t), m + cfg.outgoing + 2)
    if np.max(np.diff(t[lo:hi])) > cfg.max_gap_s:
        return found
    best, best_sse = found, np.inf
    ref = t[m]
    # a leg may stray from its line by the noise the kink's own legs showed, not by the lenient limit: a
    # wild frame absorbed into a short leg's line still shows
    limit = min(cfg.max_residual_m, max(SPLIT_NOISE_FACTOR * found.residual_m, SPLIT_MIN_RESIDUAL_M))
    for k in range(lo + 3, hi - 2):  # incoming lo..k-1, outgoing k..hi-1
        p1, v1, r1, e1 = _lines(t[lo:k] - ref, p[lo:k])
        p2, v2, r2, e2 = _lines(t[k:hi] - ref, p[k:hi])
        if not (e1 + e2 < best_sse and max(r1, r2) <= limit and v2[1] - v1[1] >= cfg.min_dv):
            continue
        s = (p2[1] - p1[1]) / (v1[1] - v2[1])
        pc = _at(p1, v1, s)
        if t[k - 1] - SPLIT_TOLERANCE_S < ref + s < t[k] + SPLIT_TOLERANCE_S and pc[1] <= cfg.beyond_y:
            best, best_sse = ContactTime(float(ref + s), pc, max(r1, r2)), e1 + e2
    return best


def contact_from_track(t: np.ndarray, p: np.ndarray, config: ContactTimerConfig | None = None,
                       start: int = 0) -> ContactTime | None:
    """The contact in a whole track of measurements t (N,) s (increasing), p (N, 3) m (finite): the
    earliest kink from measurement `start` on that passes the checks (module docstring), refined by
    `_split`; None if there is none. A kink needs one frame after its last outgoing one (for `_split`):
    a track that ends before it has none, as the timer gives none until that frame comes."""
    cfg = config or ContactTimerConfig()
    t, p = np.asarray(t, float), np.asarray(p, float)
    if t.ndim != 1 or p.shape != (len(t), 3):
        raise ValueError(f"t (N,) and p (N, 3): got {t.shape} and {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.diff(t) > 0)):
        raise ValueError("t and p must be finite and t increasing")
    for m in range(max(start, 3), len(t) - cfg.outgoing - 1):  # (as the timer: one frame past the kink's)
        found, n_in = _kink(t, p, m, cfg)
        if found is not None:
            return _split(t, p, m, n_in, cfg, found)
    return None


class ContactTimer:
    """The contact of one shot, from its measurements as they arrive (`add`); `contact` once measured."""

    def __init__(self, config: ContactTimerConfig | None = None):
        self.config = config or ContactTimerConfig()
        self._t: list[float] = []
        self._p: list[np.ndarray] = []
        self.contact: ContactTime | None = None
        self._tentative: tuple[int, int, ContactTime] | None = None  # a kink that passed, until one more frame

    def add(self, t: float, p: np.ndarray | None) -> ContactTime | None:
        """Take one measurement (t s, p (3,) m, or None for a frame without the ball); the contact the
        first time the track shows it, else None (also on every later call)."""
        if self.contact is not None or p is None:
            return None
        p = np.asarray(p, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not np.isfinite(t):
            return None  # a measurement that cannot be used is not one
        if self._t and t <= self._t[-1]:
            return None  # a repeat or an out-of-order frame
        self._t.append(float(t))
        self._p.append(p)
        t_, p_ = np.array(self._t), np.array(self._p)
        if self._tentative is not None:  # the frame after it has come: refine it as contact_from_track does
            m, n_in, found = self._tentative
            self._tentative = None
            self.contact = _split(t_, p_, m, n_in, self.config, found)
            return self.contact
        # only the measurement that has just got its last outgoing neighbour is a new candidate kink
        m = len(self._t) - 1 - self.config.outgoing
        if m >= 3:
            candidate, n_in = _kink(t_, p_, m, self.config)
            if candidate is not None:
                self._tentative = (m, n_in, candidate)
        return None

    def reject(self) -> None:
        """The contact found was not one (its window held no stroke): look on, from the frames after its
        kink, keeping the track."""
        self.contact = None
