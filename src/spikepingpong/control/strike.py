"""Strike planning: from (hit point, hit time, stroke) to a time-optimal, jerk-limited joint trajectory.

The mapping, in one place (DESIGN §7, made concrete):

1. **Contact pose.** The stroke is the paper's three joint angles for axes 3, 5 and 6 (1-based), in
   degrees. It sets the paddle's orientation at contact: the orientation the paddle has in the
   reference pose (kinematics.Q_REFERENCE, whose axes 3, 5, 6 are the paper's stroke centre 15, 60,
   0 deg) with those three axes turned to the stroke's angles. The contact pose is the closed-form IK
   of that orientation with the face centre exactly on the hit point, nearest the ready pose; all six
   joints follow from it. (Holding axes 3, 5, 6 at the stroke's angles and re-solving only axes 1, 2,
   4 cannot keep the centre on the point: axis 3 alone sets the shoulder-to-wrist distance, and a
   10 deg change moves the paddle out of what axes 1, 2, 4 can reach. Turning the stroke into an
   orientation keeps both the paper's parameters and an exact contact point.)
2. **Swing.** At contact the paddle centre moves along its face normal at `swing_speed` (m/s): the
   joint velocity is the least-effort solution of J_p(q) qd = swing_speed n (minimum norm in units
   of each joint's speed limit). Different strokes face different ways and so swing different ways:
   they send the ball to different places.
3. **Motion.** Ruckig, state to state only (its waypoint mode calls a network service and is never
   used), from the arm's current state to (q_contact, qd_contact, 0) with a minimum duration equal to
   the time left before the hit: the paddle arrives at the hit time exactly. If even the time-optimal
   motion is longer, or leaves the joint limits, the shot is skipped. After the hit a second
   time-optimal motion returns to the ready pose.
4. **Late corrections.** From about 110 ms before the hit, a time-optimal re-plan from the moving arm
   needs more time than is left. `correct_strike` instead moves the swing under way: the old swing on a
   warped clock plus a smooth joint offset, reaching the new contact state at the new hit time, accepted
   only within the joint and speed limits, 1.5x the configured acceleration (capped at the gate's) and 4x
   the planning jerk; the safety gate still checks every command (the envelope, braking).

Acceleration and jerk limits are not published for the IRB 120; the values below are assumed, and
configurable.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from spikepingpong.control.ik import ik_nearest
from spikepingpong.control.kinematics import (
    Q_MAX,
    Q_MIN,
    Q_REFERENCE,
    QD_MAX,
    QDD_MAX,
    T_TOOL0_PADDLE,
    RobotMount,
    fk_paddle,
    jacobian,
)

STROKE_JOINTS = (2, 4, 5)  # 0-based indices of axes 3, 5 and 6
DEFAULT_STROKE_DEG = (15.0, 60.0, 0.0)  # the centre of the paper's data-collection distribution
READY_Q = np.radians([0.0, -25.0, 15.0, 0.0, 60.0, 0.0])  # the reference pose, pulled back 15 deg
_T_PADDLE_TOOL0 = np.linalg.inv(T_TOOL0_PADDLE)
_IK_WEIGHTS = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.2])  # prefer moving the wrist over the arm


class StrikeInfeasible(Exception):
    """The shot cannot be struck as asked (unreachable, too late, or out of the limits); skip it."""


class Unreachable(StrikeInfeasible):
    """No contact pose exists: the face centre is out of the arm's reach in the stroke's orientation (a
    face centre moved towards the workspace's centre may still be reached)."""


@dataclass(frozen=True)
class StrikeConfig:
    """Limits and the swing. Acceleration and jerk are assumed (ABB does not publish them)."""

    max_velocity: tuple[float, ...] = tuple(QD_MAX)  # rad/s
    max_acceleration: tuple[float, ...] = tuple(float(a) for a in QDD_MAX * 2 / 3)  # rad/s^2: 40, 40, 50, 70, 70, 100
    max_jerk: tuple[float, ...] = (2000.0, 2000.0, 2500.0, 3500.0, 3500.0, 5000.0)  # rad/s^3
    swing_speed: float = 1.2  # m/s of the paddle centre along its normal at contact (all 4 regions reached)
    # s the swing keeps its contact velocity after the planned hit before it slows: a ball that arrives
    # late (System 1 is drag-free, so its balls arrive late) is still met at the swing's speed
    follow_through_s: float = 0.0
    ready: tuple[float, ...] = tuple(READY_Q)  # rad
    mount: RobotMount = field(default_factory=RobotMount)

    def __post_init__(self) -> None:
        for name in ("max_velocity", "max_acceleration", "max_jerk", "ready"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (6,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: expected 6 finite values, got {getattr(self, name)}")
        if np.any(np.asarray(self.max_acceleration) <= 0) or np.any(np.asarray(self.max_jerk) <= 0):
            raise ValueError("max_acceleration and max_jerk must be > 0")
        if not (0 <= self.swing_speed < 5):
            raise ValueError(f"swing_speed: expected 0..5 m/s, got {self.swing_speed}")
        if not (0 <= self.follow_through_s <= 0.2):
            raise ValueError(f"follow_through_s: expected 0..0.2 s, got {self.follow_through_s}")


def stroke_orientation(stroke_deg, mount: RobotMount) -> np.ndarray:
    """R_world_paddle (3, 3) for a stroke (deg): the reference pose with axes 3, 5, 6 at the stroke's angles."""
    stroke = np.asarray(stroke_deg, float)
    if stroke.shape != (3,) or not np.all(np.isfinite(stroke)):
        raise ValueError(f"stroke: expected 3 finite angles in degrees, got {stroke_deg}")
    q = Q_REFERENCE.copy()
    q[list(STROKE_JOINTS)] = np.radians(stroke)
    return mount.T_world_base[:3, :3] @ fk_paddle(q)[:3, :3]


def contact_pose(hit_point: np.ndarray, stroke_deg, mount: RobotMount, q_near: np.ndarray | None = None) -> np.ndarray:
    """Joints (6,) rad: the stroke's orientation with the face centre exactly on hit_point (world, m).

    Raises Unreachable (a StrikeInfeasible) when no IK branch within the joint limits exists.
    """
    h = np.asarray(hit_point, float)
    if h.shape != (3,) or not np.all(np.isfinite(h)):
        raise ValueError(f"hit point: expected 3 finite coordinates in m, got {hit_point}")
    T_wp = np.eye(4)
    T_wp[:3, :3] = stroke_orientation(stroke_deg, mount)
    T_wp[:3, 3] = h
    T_base_tool0 = np.linalg.solve(mount.T_world_base, T_wp) @ _T_PADDLE_TOOL0
    q = ik_nearest(T_base_tool0, READY_Q if q_near is None else q_near, weights=_IK_WEIGHTS)
    if q is None:
        raise Unreachable(f"hit point {np.round(h, 3)} m is outside the workspace for stroke "
                          f"{tuple(np.round(np.asarray(stroke_deg, float), 1))} deg")
    return q


def swing_velocity(q: np.ndarray, mount: RobotMount, speed: float) -> np.ndarray:
    """Joint velocity (6,) rad/s moving the paddle centre along its face normal at `speed` (m/s).

    The least-effort solution of J_p(q) qd = speed n: minimum norm in qd scaled by the joint speed
    limits, so every joint uses the same share of its limit. The face may turn a little as it swings;
    the racket contact accounts for that through the paddle's angular velocity.
    """
    T = fk_paddle(q, mount)
    J = (mount.T_world_base[:3, :3] @ jacobian(q, T_TOOL0_PADDLE)[:3]) * QD_MAX  # per unit of each limit
    return QD_MAX * (np.linalg.pinv(J) @ (speed * T[:3, 2]))


@dataclass
class StrikePlan:
    """An accepted strike: approach (now -> contact at t_hit), the follow-through at the contact velocity
    for `follow_s`, then retreat (-> ready)."""

    t_start: float
    t_hit: float
    q_contact: np.ndarray
    qd_contact: np.ndarray
    approach: Trajectory
    retreat: Trajectory
    follow_s: float = 0.0

    @property
    def t_end(self) -> float:
        return self.t_hit + self.follow_s + self.retreat.duration

    def sample(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) (n, 6) at the times ts (n,), as `at`."""
        out = [self.at(float(t)) for t in np.asarray(ts, float)]
        return tuple(np.array(a).reshape(len(out), 6) for a in zip(*out, strict=True))  # type: ignore[return-value]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint position, velocity, acceleration (6,) at world time t (held at the ends)."""
        if t <= self.t_hit:
            q, qd, qdd = self.approach.at_time(max(0.0, t - self.t_start))
        elif t <= self.t_hit + self.follow_s:
            return self.q_contact + self.qd_contact * (t - self.t_hit), self.qd_contact.copy(), np.zeros(6)
        else:
            q, qd, qdd = self.retreat.at_time(min(t - self.t_hit - self.follow_s, self.retreat.duration))
        return np.asarray(q), np.asarray(qd), np.asarray(qdd)


def _ruckig(cfg: StrikeConfig, q0, qd0, qdd0, q1, qd1, min_duration: float | None) -> Trajectory:
    inp = InputParameter(6)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(q0), list(qd0), list(qdd0)
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(q1), list(qd1), [0.0] * 6
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (list(cfg.max_velocity), list(cfg.max_acceleration),
                                                            list(cfg.max_jerk))
    if min_duration is not None:
        inp.minimum_duration = float(min_duration)
    traj = Trajectory(6)
    result = Ruckig(6).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise StrikeInfeasible(f"no trajectory to the contact state ({result})")
    lo, hi = np.array([e.min for e in traj.position_extrema]), np.array([e.max for e in traj.position_extrema])
    if np.any(lo < Q_MIN - 1e-9) or np.any(hi > Q_MAX + 1e-9):
        raise StrikeInfeasible("the motion would leave the joint limits")
    return traj


def _contact_state(hit_point: np.ndarray, stroke_deg, cfg: StrikeConfig, swing_speed: float | None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(q, qd) (6,) each at contact: the contact pose and the swing's joint velocity there."""
    q_c = contact_pose(hit_point, stroke_deg, cfg.mount)
    speed = cfg.swing_speed if swing_speed is None else float(swing_speed)
    if not (np.isfinite(speed) and 0 <= speed < 5):
        raise StrikeInfeasible(f"swing speed {speed} m/s: expected 0..5 m/s")
    qd_c = swing_velocity(q_c, cfg.mount, speed)
    if np.any(np.abs(qd_c) > np.asarray(cfg.max_velocity)):
        raise StrikeInfeasible("the swing would exceed a joint speed limit at contact")
    return q_c, qd_c


def _state(q_now, qd_now, qdd_now) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arm's state (q, qd, qdd) as float arrays, velocity and acceleration zero where not given."""
    q_now = np.asarray(q_now, float)
    qd_now = np.zeros(6) if qd_now is None else np.asarray(qd_now, float)
    qdd_now = np.zeros(6) if qdd_now is None else np.asarray(qdd_now, float)
    return q_now, qd_now, qdd_now


def swing_duration(hit_point: np.ndarray, stroke_deg=DEFAULT_STROKE_DEG, *, q_now: np.ndarray,
                   qd_now: np.ndarray | None = None, qdd_now: np.ndarray | None = None,
                   config: StrikeConfig | None = None, swing_speed: float | None = None) -> float:
    """s: the shortest approach from the arm's state to the contact state `plan_strike` would plan (the
    time-optimal motion, no minimum duration); raises StrikeInfeasible as `plan_strike` does."""
    cfg = config or StrikeConfig()
    q_c, qd_c = _contact_state(hit_point, stroke_deg, cfg, swing_speed)
    return float(_ruckig(cfg, *_state(q_now, qd_now, qdd_now), q_c, qd_c, None).duration)


def plan_strike(hit_point: np.ndarray, t_hit: float, stroke_deg=DEFAULT_STROKE_DEG, *, t_now: float,
                q_now: np.ndarray, qd_now: np.ndarray | None = None, qdd_now: np.ndarray | None = None,
                config: StrikeConfig | None = None, swing_speed: float | None = None) -> StrikePlan:
    """Plan the strike, or raise StrikeInfeasible (the shot is skipped, never hit late). swing_speed (m/s)
    overrides the configured one (a planner that chooses it per shot)."""
    cfg = config or StrikeConfig()
    available = float(t_hit) - float(t_now)
    if not np.isfinite(available) or available <= 0:
        raise StrikeInfeasible(f"the hit time is {available * 1000:.0f} ms away: too late")
    q_now, qd_now, qdd_now = _state(q_now, qd_now, qdd_now)
    q_c, qd_c = _contact_state(hit_point, stroke_deg, cfg, swing_speed)
    approach = _ruckig(cfg, q_now, qd_now, qdd_now, q_c, qd_c, available)
    if approach.duration > available + 1e-3:
        raise StrikeInfeasible(f"the arm needs {approach.duration * 1000:.0f} ms, only {available * 1000:.0f} ms "
                               "are left")
    follow, retreat = _after_contact(cfg, q_c, qd_c)
    return StrikePlan(float(t_now), float(t_now) + approach.duration, q_c, qd_c, approach, retreat, follow)


def _after_contact(cfg: StrikeConfig, q_c: np.ndarray, qd_c: np.ndarray) -> tuple[float, Trajectory]:
    """(the follow-through's duration, the retreat from its end to the ready pose) after a contact state."""
    follow = float(cfg.follow_through_s)
    q_f = q_c + qd_c * follow
    if follow > 0 and (np.any(q_f < Q_MIN) or np.any(q_f > Q_MAX)):
        follow, q_f = 0.0, q_c  # no room to follow through: slow down at once
    return follow, _ruckig(cfg, q_f, qd_c, np.zeros(6), np.asarray(cfg.ready), np.zeros(6), None)


def _smoothstep5(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """h, h', h'' of the quintic smoothstep 10 t^3 - 15 t^4 + 6 t^5 (0 -> 1; h', h'' zero at both ends)."""
    return (tau ** 3 * (10 - 15 * tau + 6 * tau ** 2), 30 * tau ** 2 * (1 - tau) ** 2,
            60 * tau * (1 - tau) * (1 - 2 * tau))


def _slope5(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """k, k', k'' of -4 t^3 + 7 t^4 - 3 t^5: k, k', k'' zero at 0; k(1) = 0, k'(1) = 1, k''(1) = 0."""
    return (tau ** 3 * (-4 + 7 * tau - 3 * tau ** 2), tau ** 2 * (-12 + 28 * tau - 15 * tau ** 2),
            tau * (-24 + 84 * tau - 60 * tau ** 2))


@dataclass
class CorrectedStrike:
    """A swing already under way, moved late to a new contact state (beyond re-planning: from 40 to about
    110 ms before the hit, a time-optimal re-plan from the moving arm needs more time than is left, yet
    the hit-point prediction there is about twice as good as at the last plan that could still be made).

    From `t_start` the base swing is played on a warped clock s(t) that reaches its own contact at the new
    hit time, s(t) = t0 + T tau + (T_base - T) h(tau), tau = (t - t0) / T, and a joint offset is added,
    dq h(tau) + dqd T k(tau), so that at the new hit the joints are at the new contact pose with the new
    contact velocity (h, k: quintics whose first and second derivatives vanish where they must; the
    acceleration stays continuous at both ends). After the hit: the follow-through and a retreat of its own.
    `correct_strike` builds one and refuses it where the joint limits would not hold."""

    base: StrikePlan | CorrectedStrike
    t_start: float
    t_hit: float
    q_contact: np.ndarray
    qd_contact: np.ndarray
    retreat: Trajectory
    follow_s: float = 0.0

    @property
    def depth(self) -> int:
        """How many corrections this swing is of the one first planned."""
        return 1 + (self.base.depth if isinstance(self.base, CorrectedStrike) else 0)

    def __post_init__(self) -> None:
        # the offsets from the base's own contact state, once (asking the base for it at every sample would
        # double the work with each correction of a correction)
        q_base_c, qd_base_c, _ = self.base.at(self.base.t_hit)
        self._dq, self._dqd = self.q_contact - q_base_c, self.qd_contact - qd_base_c

    @property
    def t_end(self) -> float:
        return self.t_hit + self.follow_s + self.retreat.duration

    def _swing(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) (n, 6) at times t (n,) within [t_start, t_hit]."""
        t0, T, Tb = self.t_start, self.t_hit - self.t_start, self.base.t_hit - self.t_start
        tau = np.clip((np.asarray(t, float) - t0) / T, 0.0, 1.0)
        h, h1, h2 = _smoothstep5(tau)
        k, k1, k2 = _slope5(tau)
        s = t0 + T * tau + (Tb - T) * h
        sd = 1.0 + (Tb / T - 1.0) * h1  # ds/dt
        sdd = (Tb - T) * h2 / T ** 2
        qb, qdb, qddb = self.base.sample(s)  # (the whole chain below, one pass per level)
        dq, dqd = self._dq, self._dqd
        q = qb + np.outer(h, dq) + T * np.outer(k, dqd)
        qd = qdb * sd[:, None] + np.outer(h1 / T, dq) + np.outer(k1, dqd)
        qdd = qddb * sd[:, None] ** 2 + qdb * sdd[:, None] + np.outer(h2 / T ** 2, dq) + np.outer(k2 / T, dqd)
        return q, qd, qdd

    def sample(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) (n, 6) at the times ts (n,), as `at`."""
        ts = np.asarray(ts, float)
        q, qd, qdd = (np.empty((len(ts), 6)) for _ in range(3))
        inside = (ts > self.t_start) & (ts <= self.t_hit)
        if inside.any():
            q[inside], qd[inside], qdd[inside] = self._swing(ts[inside])
        for i in np.flatnonzero(~inside):
            q[i], qd[i], qdd[i] = self.at(float(ts[i]))
        return q, qd, qdd

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint position, velocity, acceleration (6,) at world time t (held at the ends)."""
        if t <= self.t_start:
            return self.base.at(t)
        if t <= self.t_hit:
            q, qd, qdd = self._swing(np.array([t]))
            return q[0], qd[0], qdd[0]
        if t <= self.t_hit + self.follow_s:
            return self.q_contact + self.qd_contact * (t - self.t_hit), self.qd_contact.copy(), np.zeros(6)
        q, qd, qdd = self.retreat.at_time(min(t - self.t_hit - self.follow_s, self.retreat.duration))
        return np.asarray(q), np.asarray(qd), np.asarray(qdd)


LATE_CORRECTION_MAX_SHIFT_S = 0.015  # s: the largest change of the hit time a late correction makes
LATE_CORRECTION_MIN_LEFT_S = 0.02  # s: a correction needs at least this long to act
# corrections of one swing at most: each is played on the one before, so a command costs one pass per level
# (a correction a frame from about 110 ms to the 40 ms commit makes five)
LATE_CORRECTION_MAX_DEPTH = 8
# a late correction may use the acceleration the planned swings keep in reserve: this many times the
# configured limit (the default plans with two thirds of QDD_MAX), never more than the gate passes (QDD_MAX)
LATE_CORRECTION_ACCELERATION_FACTOR = 1.5
# the jerk a late correction may reach, in units of the planned swings' (assumed) jerk limits: the gate limits
# speed and acceleration, not jerk, and the servo smooths it; at 1x (the planning limit) almost every correction
# is refused, at 4x most of what an unbounded jerk gains is kept (development seed 9300, 30 shots: the mean
# contact offset 8.9 mm without corrections, 7.5 mm at 2x, 5.9 mm at 4x, 5.8 mm unbounded)
LATE_CORRECTION_JERK_FACTOR = 4.0


def correct_strike(base: StrikePlan | CorrectedStrike, hit_point: np.ndarray, t_hit: float, stroke_deg, *,
                   t_now: float, config: StrikeConfig | None = None, swing_speed: float | None = None,
                   ) -> CorrectedStrike:
    """The swing `base`, under way, moved from t_now to meet the ball at (hit_point, t_hit) with the same
    stroke and swing speed (CorrectedStrike); raises StrikeInfeasible where the corrected motion would
    leave a joint's position, velocity, acceleration or jerk limit (checked every millisecond), where
    the hit time would move by more than LATE_CORRECTION_MAX_SHIFT_S, or where too little time is left."""
    cfg = config or StrikeConfig()
    t_now, t_hit = float(t_now), float(t_hit)
    if not (np.isfinite(t_now) and np.isfinite(t_hit)):
        raise StrikeInfeasible("a late correction needs finite times")
    if not (base.t_start <= t_now < base.t_hit):
        raise StrikeInfeasible("a late correction acts on a swing under way, before its hit")
    if t_hit - t_now < LATE_CORRECTION_MIN_LEFT_S or base.t_hit - t_now < LATE_CORRECTION_MIN_LEFT_S:
        raise StrikeInfeasible(f"{(min(t_hit, base.t_hit) - t_now) * 1000:.0f} ms left: too late to correct")
    if isinstance(base, CorrectedStrike) and base.depth >= LATE_CORRECTION_MAX_DEPTH:
        raise StrikeInfeasible(f"the swing has been corrected {base.depth} times already")
    if abs(t_hit - base.t_hit) > LATE_CORRECTION_MAX_SHIFT_S:
        raise StrikeInfeasible(f"the hit time moved {abs(t_hit - base.t_hit) * 1000:.0f} ms: too far to correct")
    q_c, qd_c = _contact_state(hit_point, stroke_deg, cfg, swing_speed)
    follow, retreat = _after_contact(cfg, q_c, qd_c)
    plan = CorrectedStrike(base, t_now, t_hit, q_c, qd_c, retreat, follow)
    ts = np.linspace(t_now, t_hit, max(3, int(np.ceil((t_hit - t_now) / 1e-3)) + 1))
    q, qd, qdd = plan._swing(ts)
    if np.any(q < Q_MIN - 1e-9) or np.any(q > Q_MAX + 1e-9):
        raise StrikeInfeasible("the corrected swing would leave the joint limits")
    accel = np.minimum(np.asarray(cfg.max_acceleration) * LATE_CORRECTION_ACCELERATION_FACTOR, QDD_MAX)
    jerk = np.abs(np.diff(qdd, axis=0)) / np.diff(ts)[:, None]  # (finite differences of the sampled acceleration)
    for name, value, limit, slack in (("speed", np.abs(qd), np.asarray(cfg.max_velocity), 1.0),
                                      ("acceleration", np.abs(qdd), accel, 1.0),
                                      ("jerk", jerk, np.asarray(cfg.max_jerk) * LATE_CORRECTION_JERK_FACTOR, 1.0)):
        ratio = value.max(axis=0) / limit
        if np.any(ratio > slack):
            axis = int(np.argmax(ratio))
            raise StrikeInfeasible(f"the corrected swing would exceed axis {axis + 1}'s {name} limit "
                                   f"({ratio[axis]:.2f} x)")
    return plan


@dataclass
class Move:
    """A time-optimal motion to a pose at rest (the backswing pose before a strike), held at its end."""

    t_start: float
    q_target: np.ndarray
    trajectory: Trajectory

    @property
    def t_end(self) -> float:
        return self.t_start + self.trajectory.duration

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, qd, qdd = self.trajectory.at_time(min(max(0.0, t - self.t_start), self.trajectory.duration))
        return np.asarray(q), np.asarray(qd), np.asarray(qdd)


def backswing_pose(hit_point: np.ndarray, stroke_deg, distance: float, config: StrikeConfig | None = None,
                   ) -> np.ndarray:
    """Joints (6,) rad with the stroke's orientation and the face centre `distance` m behind hit_point
    along the face normal: where the swing starts from."""
    cfg = config or StrikeConfig()
    n = stroke_orientation(stroke_deg, cfg.mount)[:, 2]
    return contact_pose(np.asarray(hit_point, float) - distance * n, stroke_deg, cfg.mount)


def plan_move(q_target: np.ndarray, *, t_now: float, q_now: np.ndarray, qd_now: np.ndarray | None = None,
              qdd_now: np.ndarray | None = None, config: StrikeConfig | None = None) -> Move:
    """The time-optimal, jerk-limited motion from the current state to q_target at rest."""
    cfg = config or StrikeConfig()
    traj = _ruckig(cfg, *_state(q_now, qd_now, qdd_now), np.asarray(q_target, float), np.zeros(6), None)
    return Move(float(t_now), np.asarray(q_target, float).copy(), traj)
