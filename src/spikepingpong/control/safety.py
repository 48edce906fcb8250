"""The safety gate: the one place every arm command passes before it reaches a servo or the wire.

DESIGN §8, made concrete. A client (the controller, a test, a fuzzer) *submits* commands whenever it
likes; the backend *emits* one sample per servo or wire cycle, and only `emit` produces what is sent.
Every bound is per unit of time, on the emitted stream, so no number of submissions inside one cycle
adds up to more than one cycle's motion.

Each emitted sample (q, qd) at time t, from the previous one (q0, v0) at t0 (dt = t - t0):
- non-finite commands are refused (counted) and treated as a request to stop;
- the target is clamped into the joint limits;
- the velocity v = (q - q0) / dt is chosen to reach the commanded state (a moving reference's own
  speed plus a braking-distance-limited approach to its position), then bounded by the speed limits
  |v| <= QD_MAX, the acceleration limits |v - v0| <= QDD_MAX dt, and by the speed each joint can still
  shed before its limit (discrete braking law);
- the sent speed reference qd is the command's, but never more than QDD_MAX dt away from v: when the
  position is clamped or held, the speed reference follows the motion that is actually sent;
- the arm's envelope (the paddle, its handle and every link against the table, the net, the floor and
  the robot's own pedestal, with a margin) must hold at the new pose and at the pose where the arm
  would come to rest if it braked from there at QDD_MAX; otherwise the gate brakes instead;
- when the client falls silent for `watchdog_timeout`, the gate brakes to rest and holds (one watchdog
  event per silence, however long);
- optionally (EGM), every sample stays within a tracking bound of the robot's measured joints: the
  stream brakes inside a window of 80 % of it that moves with the robot. A measurement that jumps beyond
  the bound (a desynchronisation) makes the gate hold the measured pose; a robot that, continuous with
  itself, falls behind beyond it faster than the stream can brake (it was stopped, or its references
  came late) is returned to within the bounds above, never by a jump, and meanwhile may be led by up to
  the stream's braking distance beyond the bound. Each is reported as a fault.

Braking replaces the old "hold the last command": a hold at speed is a step in velocity, which the
acceleration bound forbids. The gate is safe by induction: each accepted sample leaves a checked way
to stop, and braking follows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.control.kinematics import (
    JOINT_AXES,
    JOINT_ORIGINS,
    PADDLE_OFFSET_M,
    Q_MAX,
    Q_MIN,
    QD_MAX,
    QDD_MAX,
    R_LINK6_TOOL0,
    T_TOOL0_PADDLE,
    RobotMount,
    _fk_kernel,
)

EGM_PERIOD = 0.004  # s: EGM runs at 250 Hz (ABB Application manual EGM, 3HAC073318-001)

# --- The arm's geometry, as the envelope sees it ---------------------------------------------------
LINK_RADIUS = 0.055  # m: the IRB 120's castings as capsules of about their half-width (also drawn so)
HANDLE_RADIUS = 0.02  # m: the paddle's handle, flange to blade
BLADE_HALF_THICKNESS = 0.01  # m: the blade with its rubbers
PEDESTAL_RADIUS = 0.10  # m: the column the arm stands on, from the floor to its base
TABLE_DEPTH = C.TABLE_HEIGHT  # m: the table with its frame and legs is a solid block down to the floor
NET_HALF_THICKNESS = 0.01  # m
# m, per joint: no point of the arm's surface lies farther from joint j's axis than the chain after
# joint j's origin (and the paddle), so a change dq moves no point more than sum_j REACH_PER_JOINT_M[j] |dq_j|
# (the wrist's joints move far less of the arm than the base's: 0.28 m for axis 6 against 1.28 m for axis 1)
REACH_PER_JOINT_M = np.array([float(np.sum(np.linalg.norm(JOINT_ORIGINS[j + 1:], axis=1))) for j in range(6)]) \
    + PADDLE_OFFSET_M + C.PADDLE_RADIUS + LINK_RADIUS


@dataclass(frozen=True)
class SafetyConfig:
    """What the gate allows. Times in s, distances in m.

    `tracking_window`: the longest lag an IRB 120 shows behind a full-speed command stream. The servo's
    12 ms transport delay and 4 ms low-pass, one EGM cycle each way and the feedback's own age make
    about 24 ms; twice that is the window, so a command may lead the measured joints by at most
    QD_MAX * 0.048 s (12 deg on axes 1-3), but for a robot that fell behind faster than the stream can
    brake, which the stream returns to and meanwhile may lead by up to its braking distance more. Only
    the EGM endpoint applies it (it measures the robot).
    """

    period: float = EGM_PERIOD  # s: the nominal cycle (the first sample after a reset uses it)
    watchdog_timeout: float = 0.020  # s without a submission before the gate brakes (5 EGM cycles)
    margin: float = 0.02  # m the arm keeps from every obstacle of the envelope
    tracking_window: float = 0.048  # s (see above)
    max_gap: float = 0.1  # s: after a longer gap between samples the arm is taken to have stopped
    mount: RobotMount = field(default_factory=RobotMount)

    def __post_init__(self) -> None:
        for name in ("period", "watchdog_timeout", "tracking_window", "max_gap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SafetyConfig.{name}: expected > 0 s, got {getattr(self, name)}")
        if not self.margin >= 0:
            raise ValueError(f"SafetyConfig.margin: expected >= 0 m, got {self.margin}")

    @property
    def tracking_bound(self) -> np.ndarray:
        """(6,) rad: how far a command may be from the measured joints."""
        return QD_MAX * self.tracking_window


@dataclass
class SafetyCounters:
    """Events, not samples: a long silence is one watchdog event, a run of clamped samples one each."""

    rejected_nonfinite: int = 0  # submissions with NaN or inf
    clamped_limits: int = 0  # submissions outside the joint limits
    clamped_motion: int = 0  # samples whose speed or acceleration had to be bounded
    blocked_envelope: int = 0  # samples that would have entered the envelope: the gate braked instead
    watchdog_holds: int = 0  # silences of the client longer than the timeout
    tracking_limited: int = 0  # runs of samples braked by the tracking window (a slow or stuck robot, EGM)
    tracking_holds: int = 0  # measurements that jumped beyond the tracking bound (EGM): the measured pose held
    tracking_returns: int = 0  # a robot that fell behind beyond the bound (EGM): the stream returned to it smoothly

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


# the paddle's pose on tool0, as the compiled clearance reads it
_R_TOOL0_PADDLE = np.ascontiguousarray(T_TOOL0_PADDLE[:3, :3])
_P_TOOL0_PADDLE = np.ascontiguousarray(T_TOOL0_PADDLE[:3, 3])


class Envelope:
    """Where the arm may be: clear of the table (a block from its surface to the floor), the net, the
    floor and the robot's pedestal. `clearance(q)` is the smallest distance (m) from the arm's surface
    (the paddle's blade and handle, links as capsules) to any obstacle; negative inside one."""

    def __init__(self, mount: RobotMount | None = None):
        self.mount = mount or RobotMount()
        T = self.mount.T_world_base
        self._R_wb, self._p_wb = T[:3, :3].copy(), T[:3, 3].copy()
        self._pedestal_xy = T[:2, 3].copy()
        self._pedestal_top = float(T[2, 3])
        hw, hl = C.HALF_WIDTH, C.HALF_LENGTH
        self._lo = np.array([[-hw, -hl, -TABLE_DEPTH], [-C.NET_HALF_LENGTH, -NET_HALF_THICKNESS, 0.0]])[:, None]
        self._hi = np.array([[hw, hl, 0.0], [C.NET_HALF_LENGTH, NET_HALF_THICKNESS, C.NET_HEIGHT]])[:, None]
        ang = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
        self._rim = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1) * C.PADDLE_RADIUS  # paddle frame
        self._u = np.linspace(0.0, 1.0, 7)[None, :, None]  # samples along a segment
        # the links from the shoulder (joint 2) on, the handle, and the blade: fixed radii, and which
        # can reach the pedestal (all but the upper arm's root segment, which stands on it)
        self._links = [i for i in range(1, 6) if np.linalg.norm(JOINT_ORIGINS[i]) > 1e-9]
        n = self._u.shape[1]
        self._radius = np.concatenate([np.full(n * len(self._links), LINK_RADIUS), np.full(n, HANDLE_RADIUS),
                                       np.full(len(ang) + 1, BLADE_HALF_THICKNESS)])
        self._distal = np.ones(len(self._radius), bool)
        self._distal[:n] = False
        self._link_index = np.array(self._links, np.int64)
        self.clearance(np.zeros(6))  # compile (or load) the kernel now, not inside a 4 ms EGM cycle

    def surface_points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(points (M, 3) world m, radius (M,) m, distal (M,) bool): sample points of the arm's surface
        and how far the surface stands out from each; `distal` marks the parts that can reach the
        pedestal (everything past the shoulder's own link)."""
        R, p = self._R_wb, self._p_wb
        joints = [p]
        for i in range(6):  # the chain of kinematics.fk_frames, with 3x3 rotations only
            p = p + R @ JOINT_ORIGINS[i]
            R = R @ _rot(JOINT_AXES[i], float(q[i]))
            joints.append(p)
        R_pad = R @ R_LINK6_TOOL0 @ T_TOOL0_PADDLE[:3, :3]
        centre = p + R @ R_LINK6_TOOL0 @ T_TOOL0_PADDLE[:3, 3]
        J = np.array(joints)
        a = J[[i for i in self._links]]  # the joint each link starts at (joint i+1's origin is J[i+1])
        b = J[[i + 1 for i in self._links]]
        a, b = np.vstack([a, p[None]]), np.vstack([b, centre[None]])
        seg = (a[:, None] + self._u * (b - a)[:, None]).reshape(-1, 3)
        rim = centre + self._rim @ R_pad.T
        return np.vstack([seg, centre[None], rim]), self._radius, self._distal

    def clearance(self, q: np.ndarray) -> float:
        """Smallest distance (m) from the arm to an obstacle at joints q (6,) rad; negative inside
        (`surface_points` and the distances to the boxes, the floor and the pedestal, compiled: the gate
        asks at every EGM cycle that moves the arm)."""
        q = np.ascontiguousarray(q, np.float64)  # one compiled version: the one made with the envelope
        if q.shape != (6,):
            raise ValueError(f"clearance: expected 6 joint angles, got shape {q.shape}")
        if not np.isfinite(q).all():
            return float("nan")  # as the distances would be (the kernel's min would pass over a NaN)
        return float(_clearance_kernel(q, self._R_wb, self._p_wb, JOINT_AXES, JOINT_ORIGINS, R_LINK6_TOOL0,
                                       _R_TOOL0_PADDLE, _P_TOOL0_PADDLE, self._link_index, self._u[0, :, 0], self._rim,
                                       self._radius, self._distal, self._lo[:, 0], self._hi[:, 0],
                                       C.FLOOR_Z, self._pedestal_xy, self._pedestal_top, PEDESTAL_RADIUS))


@njit(cache=True)
def _clearance_kernel(q, R_wb, p_wb, axes, origins, R_tool, R_tp, p_tp, links, u, rim, radius, distal, lo, hi,
                      floor_z, pedestal_xy, pedestal_top, pedestal_radius) -> float:
    """Envelope.clearance in one pass: the surface points of `surface_points` (the same samples, in the same
    order, on the chain of the compiled forward kinematics), each one's distance to the boxes (lo, hi
    (B, 3)), the floor and, for the distal parts, the pedestal, less its radius; the smallest."""
    n_links, n_u, n_rim = links.shape[0], u.shape[0], rim.shape[0]
    frames = np.empty((7, 4, 4))
    _fk_kernel(q, axes, origins, R_tool, frames)  # the base frame's joints 1..6 and tool0
    J = np.empty((7, 3))  # the world's joint origins: the base, then joints 2..6 and the flange
    J[0] = p_wb
    for i in range(6):
        J[i + 1] = p_wb + R_wb @ np.ascontiguousarray(frames[i, :3, 3])
    R_tool0 = R_wb @ np.ascontiguousarray(frames[6, :3, :3])
    R_pad = R_tool0 @ R_tp
    p = J[6]
    centre = p + R_tool0 @ p_tp
    pts = np.empty(((n_links + 1) * n_u + 1 + n_rim, 3))
    m = 0
    for k in range(n_links + 1):  # the links, then the handle (flange to the blade's centre)
        a = J[links[k]] if k < n_links else p
        b = J[links[k] + 1] if k < n_links else centre
        for j in range(n_u):
            pts[m] = a + u[j] * (b - a)
            m += 1
    pts[m] = centre
    m += 1
    for k in range(n_rim):
        pts[m] = centre + R_pad @ rim[k]
        m += 1
    best = np.inf
    for m in range(pts.shape[0]):
        x, y, z = pts[m, 0], pts[m, 1], pts[m, 2]
        d = z - floor_z
        for bx in range(lo.shape[0]):
            out2, inside = 0.0, -np.inf
            for ax in range(3):
                g = max(lo[bx, ax] - pts[m, ax], pts[m, ax] - hi[bx, ax])
                if g > 0.0:
                    out2 += g * g
                inside = max(inside, g)
            d = min(d, math.sqrt(out2) + min(inside, 0.0))
        if distal[m]:
            dx, dy = x - pedestal_xy[0], y - pedestal_xy[1]
            radial = math.sqrt(dx * dx + dy * dy) - pedestal_radius
            above = z - pedestal_top
            d = min(d, math.hypot(max(radial, 0.0), above) if above > 0 else radial)
        best = min(best, d - radius[m])
    return best


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation about a coordinate axis (the IRB 120's joints turn about x or y or z)."""
    c, s = math.cos(angle), math.sin(angle)
    if axis[0]:
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis[1]:
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


TRACKING_SOFT = 0.8  # of the tracking bound: the window the stream brakes within, leaving a margin to the bound
# a measured pose farther from the last than QD_MAX x elapsed x DESYNC_FACTOR + DESYNC_SLACK is a jump (a
# desynchronisation), not motion: the factor for the feedback's timing jitter, the slack (rad) for its noise
DESYNC_FACTOR = 1.25
DESYNC_SLACK = math.radians(0.5)
# the joint limits as float64 arrays, as the compiled kernels read them
_QD_A, _QDD_A, _QMIN_A, _QMAX_A = (np.array(a, float) for a in (QD_MAX, QDD_MAX, Q_MIN, Q_MAX))


@njit
def _brake(distance: float, a: float, dt: float) -> float:
    """The highest speed (rad/s) from which steps of dt, each shedding at most a (= accel * dt, rad/s),
    stop within `distance` (rad), landing on it exactly: with n = floor(v / a), the distance covered
    is D(v) = dt ((n + 1) v - a n (n + 1) / 2), inverted here. From v = _brake(d), the next step's limit
    is exactly v - a, so braking along it never needs more than the bound."""
    s = max(distance, 0.0) / dt
    n = math.floor((math.sqrt(1.0 + 8.0 * s / a) - 1.0) * 0.5)
    return min((s + a * n * (n + 1) * 0.5) / (n + 1), (n + 1) * a)


@njit
def _motion(q0, v0, q_t, qd_t, has_want, dt, w_low, w_high, w_speed, has_window):
    """One sample's motion, joint by joint (compiled: it is on the EGM reply path). From the last
    sample (q0, v0), towards the reference (q_t, qd_t) if `has_want` (else to rest), within the speed,
    acceleration and joint-limit braking bounds, and, with `has_window`, the moving tracking window
    (w_low, w_high, moving at w_speed) bounding what is wanted. Returns (q, v, any bound applied)."""
    q = np.empty(6)
    v = np.empty(6)
    clamped = False
    for j in range(6):
        a, vmax, lo, hi = _QDD_A[j] * dt, _QD_A[j], _QMIN_A[j], _QMAX_A[j]
        want = 0.0
        if has_want:
            e = q_t[j] - (q0[j] + qd_t[j] * dt)  # the reference's place, against where its speed takes us
            want = qd_t[j] + math.copysign(min(abs(e) / dt, _brake(abs(e), a, dt)), e)
            if has_window:
                # the tracking window, relative to its own motion, bounds what is wanted; it never
                # overrides the hard bounds below (what it cannot hold, the tracking bound catches)
                wv = min(max(w_speed[j], -vmax), vmax)
                w_lo = wv - _brake(q0[j] - w_low[j], a, dt)
                w_hi = wv + _brake(w_high[j] - q0[j], a, dt)
                want = min(max(want, w_lo), max(w_lo, w_hi))
        low = max(want, -vmax, v0[j] - a, -_brake(q0[j] - lo, a, dt))
        vj = min(low, vmax, v0[j] + a, _brake(hi - q0[j], a, dt))
        clamped = clamped or abs(vj - want) > 1e-9
        q[j] = min(max(q0[j] + vj * dt, lo), hi)
        v[j] = vj
    return q, v, clamped


class SafetyLayer:
    """The gate (module docstring). Stateful: it remembers the last sample it emitted (position and
    velocity), the client's latest submission and when it came."""

    def __init__(self, config: SafetyConfig | None = None):
        self.config = config or SafetyConfig()
        self.counters = SafetyCounters()
        self.envelope = Envelope(self.config.mount)
        # compile (or load) the motion kernel now, not on the first robot packet: EGM's reply deadline
        # is 4 ms and a first compile takes seconds
        _motion(_QMIN_A, np.zeros(6), _QMIN_A, np.zeros(6), True, EGM_PERIOD, _QMIN_A, _QMAX_A, np.zeros(6), True)
        self._q: np.ndarray | None = None
        self._v = np.zeros(6)  # rad/s: the velocity of the last emitted step
        self._qd = np.zeros(6)  # rad/s: the speed reference sent with it
        # the last pose whose clearance was computed exactly, and that clearance (m): every pose within
        # REACH_PER_JOINT_M . |dq| of it is bounded from it without the kinematics
        self._ref_q = np.zeros(6)
        self._ref_clearance = -math.inf
        self._t: float | None = None
        self._wanted: tuple[np.ndarray, np.ndarray] | None = None
        self._submitted_at: float | None = None
        self._limited = False  # the last sample stood at the tracking window's edge
        self._returning = False  # beyond the tracking bound of a continuous robot: returning to it
        self._measured: tuple[float, np.ndarray] | None = None  # (s, rad (6,)): the last measured joints
        self._silent = False

    @property
    def ready(self) -> bool:
        return self._q is not None

    @property
    def last_emit(self) -> float:
        """When the last sample was emitted (s, the wire's clock); -inf before the first."""
        return -math.inf if self._t is None else self._t

    def reset(self, q_measured: np.ndarray, now: float | None = None) -> None:
        """Start at rest at the measured position (on connect, after a restart, after a fault). Any
        earlier submission is forgotten: the arm holds until the client speaks again."""
        q = np.asarray(q_measured, float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"SafetyLayer.reset: expected 6 finite joints, got {q}")
        self._q = np.minimum(np.maximum(q, Q_MIN), Q_MAX)
        self._v = np.zeros(6)
        self._qd = np.zeros(6)
        self._ref_q, self._ref_clearance = self._q.copy(), self.envelope.clearance(self._q)
        self._t = now
        self._wanted = None
        self._submitted_at = None
        self._silent = False
        self._limited = False
        self._measured = None
        self._returning = False

    # -- the client's side --------------------------------------------------------------------------
    def submit(self, q: np.ndarray, qd: np.ndarray, now: float) -> None:
        """The command the client wants from now on (rad, rad/s), at client time `now` (s)."""
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        self._submitted_at, self._silent = now, False
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            self.counters.rejected_nonfinite += 1
            self._wanted = None  # a request to stop
            return
        qc = np.minimum(np.maximum(q, Q_MIN), Q_MAX)
        if not np.array_equal(qc, q):
            self.counters.clamped_limits += 1
        self._wanted = (qc, np.minimum(np.maximum(qd, -QD_MAX), QD_MAX))

    def silent(self, now: float) -> bool:
        """The watchdog: True once the client has said nothing for watchdog_timeout (s). Counts one
        event per silence."""
        if self._submitted_at is None:
            return False
        if now - self._submitted_at > self.config.watchdog_timeout:
            if not self._silent:
                self.counters.watchdog_holds += 1
                self._silent = True
            return True
        return False

    # -- the wire's side ----------------------------------------------------------------------------
    def emit(self, now: float, q_measured: np.ndarray | None = None, client_now: float | None = None,
             stop: bool = False, qd_measured: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The sample (q rad (6,), qd rad/s (6,)) to send at `now` (s, the wire's clock), which becomes
        the gate's state. With `q_measured` (rad) the tracking window applies; it moves at the robot's
        mean speed since the last measured sample, or, with none in the last max_gap, at `qd_measured`
        (rad/s, the endpoint's estimate). The watchdog reads the client's clock, `client_now` (default:
        `now`). `stop`: brake whatever was submitted (a return to a robot that fell behind goes on)."""
        if self._q is None:
            raise RuntimeError("SafetyLayer.emit before reset(q_measured): the arm's position is unknown")
        cfg = self.config
        dt = cfg.period if self._t is None else now - self._t
        if dt <= 1e-6:  # no time has passed: the same sample again
            return self._q.copy(), self._qd.copy()
        if dt > cfg.max_gap:  # the stream stopped long enough for the arm to stand still: start from rest
            self._v, dt = np.zeros(6), cfg.period
        silent = self.silent(now if client_now is None else client_now)
        wanted = None if stop or silent else self._wanted
        # a gap of several cycles (lost or superseded packets) is stepped through cycle by cycle, so the
        # sample lands where an unbroken stream would have been, within the same bounds
        n = max(1, math.ceil(dt / cfg.period - 1e-9))
        windows: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = [None] * n
        jumped = False
        if q_measured is not None and not np.all(np.isfinite(q_measured)):
            q_measured = None  # a measurement with NaN or inf is none (the EGM decoder refuses them already)
        if q_measured is not None:
            # the tracking window round the measured joints acts as joint limits moving with the robot:
            # the stream brakes within it (a slow or stuck robot is followed, not outrun, and never with
            # a step in velocity)
            qm = np.asarray(q_measured, float)
            soft = TRACKING_SOFT * cfg.tracking_bound
            vm = np.zeros(6) if qd_measured is None else np.asarray(qd_measured, float)
            if not np.isfinite(vm).all():
                vm = np.where(np.isfinite(vm), vm, 0.0)
            last = self._measured
            if last is not None and now - last[0] > 1e-6:
                elapsed = now - last[0]
                # farther from the last measured pose than the arm can move in the time between: a jump
                jumped = bool(np.any(np.abs(qm - last[1]) > QD_MAX * elapsed * DESYNC_FACTOR + DESYNC_SLACK))
                if elapsed <= cfg.max_gap:
                    # the window's speed is the robot's mean speed since the last sample, from its measured
                    # poses, not the estimate from its last two packets: an endpoint starved of CPU reads
                    # its packets in bursts, whose last two are a noisy speed, and the stream riding the
                    # window's edge at a speed the robot does not keep outruns it
                    vm = (qm - last[1]) / elapsed
            else:
                jumped = True  # nothing to compare with: a measurement beyond the bound is not followed
            vm = np.minimum(np.maximum(vm, -QD_MAX), QD_MAX)
            self._measured = (now, qm.copy())
            for i in range(n):
                # the window of sub-step i is where it stood then: the measurement is of `now`, the end of
                # the gap, and the window moves at the measured speed (as _motion assumes). A window held
                # at its final place for the whole gap would let each sub-step ride its moving edge and
                # carry the stream past it by the gap's length
                centre = qm - vm * ((n - 1 - i) * dt / n)
                windows[i] = (np.maximum(Q_MIN, centre - soft), np.minimum(Q_MAX, centre + soft), vm)
            if self._returning:  # back to the robot, whatever the client says (or its silence)
                wanted = (qm, np.zeros(6))
        q0, v0 = self._q, self._v
        counted = (self.counters.clamped_motion, self.counters.blocked_envelope)
        self._steps(wanted, dt, windows)
        if q_measured is not None and np.any(np.abs(self._q - qm) > cfg.tracking_bound):
            if jumped:  # a desynchronisation (or nothing to tell it from one): hold the measured pose
                self.counters.tracking_holds += 1
                self.reset(qm, now)
                self._measured = (now, qm.copy())
                return self.preview()
            if not self._returning:
                # the robot, continuous with itself, fell behind faster than the stream can brake (it was
                # stopped, or late replies froze its reference): the stream returns to it within its own
                # bounds from this very sample, rather than jumping there, until it is back in the window;
                # meanwhile it may lead the robot by up to its braking distance beyond the bound
                self.counters.tracking_returns += 1
                self._returning = True
                wanted = (qm, np.zeros(6))
                self._q, self._v = q0, v0
                self.counters.clamped_motion, self.counters.blocked_envelope = counted
                self._steps(wanted, dt, windows)
        q, v = self._q, self._v
        if q_measured is not None:
            at_edge = bool(np.any(np.abs(q - qm) >= 0.999 * soft))
            if at_edge and not self._limited:
                self.counters.tracking_limited += 1
            self._limited = at_edge
            if self._returning and not at_edge:
                self._returning = False
        self._t = now
        self._qd = v if wanted is None else np.minimum(np.maximum(wanted[1], v - QDD_MAX * dt / n),
                                                        v + QDD_MAX * dt / n)
        return q.copy(), self._qd.copy()

    def _steps(self, wanted: tuple[np.ndarray, np.ndarray] | None, dt: float,
               windows: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None]) -> None:
        """The motion over dt (s) in len(windows) equal sub-steps, each within its own window."""
        for window in windows:
            self._q, self._v = self._step(wanted, dt / len(windows), window)

    def preview(self) -> tuple[np.ndarray, np.ndarray]:
        """The last sample emitted (what the arm is being sent now), without changing anything."""
        if self._q is None:
            raise RuntimeError("SafetyLayer.preview before reset(q_measured)")
        return self._q.copy(), self._qd.copy()

    def _step(self, wanted: tuple[np.ndarray, np.ndarray] | None, dt: float,
              window: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One sample's motion (the compiled `_motion`), then the envelope. `window` (low rad, high rad,
        their speed rad/s, each (6,)): moving limits bounding what is wanted."""
        assert self._q is not None
        has_window = window is not None and wanted is not None
        w = window if window is not None else (_QMIN_A, _QMAX_A, _QD_A)  # (unused without a window)
        q_t, qd_t = (self._q, self._v) if wanted is None else wanted
        qa, va, clamped = _motion(self._q, self._v, q_t, qd_t, wanted is not None, dt, w[0], w[1], w[2],
                                  has_window)
        if clamped:
            self.counters.clamped_motion += 1
        if not self._clear(self._q, qa, va):
            self.counters.blocked_envelope += 1
            va = self._v - np.sign(self._v) * np.minimum(np.abs(self._v), QDD_MAX * dt)  # brake along the checked way
            qa = np.minimum(np.maximum(self._q + va * dt, Q_MIN), Q_MAX)
            self._ref_q, self._ref_clearance = qa.copy(), self.envelope.clearance(qa)
        return qa, (qa - self._q) / dt

    def _clear(self, q0: np.ndarray, q: np.ndarray, v: np.ndarray) -> bool:
        """The new pose, and the way to rest from it, keep the margin (or, if the arm already stands
        closer, get no closer).

        No point of the arm moves farther than sum_j REACH_PER_JOINT_M[j] |dq_j| for a joint change dq,
        so a pose (and the way to rest from it, which stays in the box between the two) that is close
        enough, in joint space, to the last pose whose clearance was computed needs no kinematics."""
        if np.array_equal(q, q0):
            return True
        q_rest = np.minimum(np.maximum(q + v * np.abs(v) / (2 * QDD_MAX), Q_MIN), Q_MAX)
        d_ref = np.abs(q - self._ref_q)
        far = float(REACH_PER_JOINT_M @ (d_ref + np.abs(q_rest - q)))
        if self._ref_clearance - far >= self.config.margin:
            return True
        # where the arm stands now: bounded from the reference if that settles it, else computed
        c0 = self._ref_clearance - float(REACH_PER_JOINT_M @ np.abs(q0 - self._ref_q))
        need = self.config.margin if c0 >= self.config.margin else min(self.config.margin,
                                                                        self.envelope.clearance(q0))
        at_q = self.envelope.clearance(q)
        # written to fail closed: a clearance that is not a number is not clear
        if not at_q >= need or any(not self.envelope.clearance(p) >= need for p in (q_rest, 0.5 * (q + q_rest))):
            return False
        self._ref_q, self._ref_clearance = q.copy(), at_q
        return True
