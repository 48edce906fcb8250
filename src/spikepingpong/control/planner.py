"""A model-based stroke planner: the stroke (and swing speed) whose predicted return lands on the target.

Beyond the paper (which learns the stroke by imitation). Given what the controller predicts (never the
truth): the ball's last filtered states and the hit point, it

1. flies the ball on to the hit point's plane with our physics (`physics.landing.fly_to_plane`: the
   rollout's RK4 step and table bounce, compiled) for its incoming velocity and spin there. The spin is
   the EKF's estimate when the controller has one; with System 1 it is the topspin our bounce model
   gives the ball on the robot's half (see `incoming`);
2. for a stroke s (the paper's three angles for axes 3, 5, 6, deg) and a swing speed puts the paddle
   face at the hit point in the stroke's orientation (`strike.stroke_orientation`, compiled here),
   moving along its normal, its centre on the ball's contact point, as the strike planner will, and
   applies the racket contact model (`physics.contact`, the same compiled function the rollout uses);
3. flies the return to where it first comes down on the table's plane (`physics.landing`);
4. solves by Levenberg-Marquardt on [(landing - target) / sigma_land, the shortfall under and the
   excess over the band it should cross the net in (`net_margin_m`, `net_ceiling_m`: a return that
   skims the net or a steep lob is fragile), (s - centre) / sigma_prior, (speed - 1.2 m/s) /
   sigma_speed] with forward-difference Jacobians (the candidates of an iteration are one batch).
   Landing is two equations in four unknowns: the weak prior picks the solution nearest the paper's
   stroke centre and the default swing speed;
5. keeps the answer only if the arm can make it: the contact pose must exist within the joint limits
   and the swing within the speed limits (`strike.contact_pose`, `swing_velocity`); otherwise it
   backs off towards the prior's mean. Where that fails too (a ball high at the table's corner is
   beyond the arm's reach in every tilt near the paper's), the face tilt (axes 3 and 5) moves the
   least to where the arm reaches, and the landing is solved again with the twist and the swing speed
   alone: a return that lands off the target rather than a ball met by a paddle at rest.

It is a `StrokePolicy` with `revise = True`: the controller asks it again at each re-plan until the
swing is committed, so the stroke follows the prediction as it sharpens; each solve starts from the
shot's last. It answers four values, the stroke and the swing speed (`plan_speed=False`: three).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.control.kinematics import (
    JOINT_AXES,
    Q_REFERENCE,
    QD_MAX,
    R_LINK6_TOOL0,
    T_TOOL0_PADDLE,
    RobotMount,
)
from spikepingpong.control.strike import (
    DEFAULT_STROKE_DEG,
    STROKE_JOINTS,
    StrikeConfig,
    StrikeInfeasible,
    contact_pose,
    stroke_orientation,
    swing_velocity,
)
from spikepingpong.geometry import rot
from spikepingpong.physics import DEFAULT, PhysicsParams
from spikepingpong.physics.landing import _return_packed, fly_to_plane, return_constants, return_landing

# the declared decision time (s) on the reference machine: the p90 of `bench policies` (p50 0.6 ms, p90
# 2.5 ms); the controller charges it on the simulated clock at every ask. The reach fallback's search
# (`_reach`, the first in a shot whose ball is beyond the arm's reach) takes the p99 from 4.5 to 13.6 ms
# (one run of each); those few asks act later on a real machine than the simulator charges
DECLARED_LATENCY_S = 0.0025

# deg: how far the reach fallback (StrokePlanner._reach) moves the face tilt, nearest first, in eight
# directions of the (axis 3, axis 5) plane
REACH_STEPS_DEG = (4.0, 8.0, 12.0, 16.0, 20.0)
REACH_BISECTIONS = 2  # then the step that reached is halved towards the last that did not: within 1 deg
_REACH_DIRECTIONS = np.array([[np.cos(a), np.sin(a)] for a in np.radians(np.arange(0, 360, 45))])


@dataclass(frozen=True)
class PlannerConfig:
    centre: tuple[float, float, float] = DEFAULT_STROKE_DEG  # deg: the prior's mean
    prior_sigma_deg: tuple[float, float, float] = (15.0, 15.0, 30.0)  # weak: resolves the redundant angle
    lower_deg: tuple[float, float, float] = (-5.0, 30.0, -50.0)  # the box searched (the paper collects
    upper_deg: tuple[float, float, float] = (35.0, 90.0, 50.0)  # within 15+-10, 60+-10, 0+-20)
    # the swing speed is planned too (a long return needs more of it): prior mean strike.swing_speed
    plan_speed: bool = True
    speed_sigma: float = 0.5  # m/s
    speed_bounds: tuple[float, float] = (0.6, 2.0)  # m/s
    landing_sigma_m: float = 0.01
    # the band the return's centre should cross the net's plane in: its underside net_margin_m above the
    # net, its centre at most net_ceiling_m over the table. The landing is two equations in four unknowns,
    # so a target is reached by a low drive and by a high lob alike; both ends are fragile to what the
    # planner cannot know exactly (the incoming spin, the face's angle as executed): a drive that clears
    # by 3 cm in the model meets the net, a lob lands short or long. Development seed 9100 (planner +
    # physics, camera model, 194 shots, a 3 cm margin and no ceiling): drives below 0.3 m returned 64 %
    # within 30 cm, lobs above 1.1 m 64 %, the band between 93-100 %. The values were chosen on
    # development seeds 9100 and 9200 (margin 0.03 / 0.08 / 0.15 / 0.25 m, ceiling none / 1.05 / 0.95 m).
    net_margin_m: float = 0.25
    net_ceiling_m: float = 0.95
    iterations: int = 8
    fd_step: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 0.01)  # deg, deg, deg, m/s
    tolerance_m: float = 0.002  # stop once the predicted landing is this close and the step is small
    flight_dt_s: float = 0.02  # s: RK4 steps of the planner's flights (within 1e-4 mm of 1 ms steps)
    params: PhysicsParams = field(default_factory=lambda: DEFAULT)  # the planner's model of the ball
    strike: StrikeConfig = field(default_factory=StrikeConfig)  # the swing speed and the arm's mount

    def __post_init__(self) -> None:
        for name in ("centre", "prior_sigma_deg", "lower_deg", "upper_deg"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name}: expected 3 finite angles in degrees, got {getattr(self, name)}")
        if np.any(np.asarray(self.prior_sigma_deg) <= 0) or np.any(np.asarray(self.lower_deg)
                                                                    >= np.asarray(self.upper_deg)):
            raise ValueError("prior_sigma_deg must be > 0 and lower_deg < upper_deg")
        lo, hi = self.speed_bounds
        if not (0 < lo < hi < 5 and self.speed_sigma > 0):
            raise ValueError(f"speed_bounds: expected 0 < low < high < 5 m/s, got {self.speed_bounds}")
        if (self.iterations < 1 or min(self.fd_step) <= 0 or self.landing_sigma_m <= 0
                or not 0 < self.flight_dt_s <= 0.05):
            raise ValueError("iterations >= 1, fd_step > 0, landing_sigma_m > 0 and 0 < flight_dt_s <= 0.05 "
                             "are required")
        if not (self.net_margin_m >= 0 and C.NET_HEIGHT + self.params.ball_radius + self.net_margin_m
                < self.net_ceiling_m):
            raise ValueError(f"net_margin_m >= 0 and a ceiling above the net plus the margin are required, got "
                             f"{self.net_margin_m} and {self.net_ceiling_m} m")

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (4,) of the planned variables: the three angles (deg) and the swing speed (m/s)."""
        sp = self.strike.swing_speed
        lo, hi = (self.speed_bounds if self.plan_speed else (sp, sp))
        return np.r_[self.lower_deg, lo], np.r_[self.upper_deg, hi]

    def mean(self) -> np.ndarray:
        return np.r_[self.centre, self.strike.swing_speed]

    def sigma(self) -> np.ndarray:
        return np.r_[self.prior_sigma_deg, self.speed_sigma]


@dataclass(frozen=True)
class Incoming:
    """The ball as the planner expects it at the hit: p (3,) m, v (3,) m/s, w (3,) rad/s."""

    p: np.ndarray
    v: np.ndarray
    w: np.ndarray


@dataclass(frozen=True)
class Plan:
    stroke_deg: np.ndarray  # (3,)
    swing_speed: float  # m/s
    landing_xy: np.ndarray  # (2,) m, predicted
    z_net: float  # m, the predicted centre height over the net
    miss_m: float  # m, predicted landing distance to the target
    feasible: bool
    iterations: int
    compute_s: float


@njit(cache=True)
def _orient_kernel(S, pre, axes, out):
    """out[m] = pre[0] R(a0, s0) pre[1] R(a1, s1) pre[2] R(a2, s2) pre[3] for strokes S (M, 3) deg: the
    stroke's R_world_paddle (`strike.stroke_orientation`), R(a, s) by Rodrigues as geometry.rot."""
    rm = np.empty((3, 3))
    for m in range(S.shape[0]):
        acc = pre[0].copy()
        for k in range(3):
            x, y, z = axes[k, 0], axes[k, 1], axes[k, 2]
            a = np.radians(S[m, k])
            c, s = np.cos(a), np.sin(a)
            t = 1.0 - c
            rm[0, 0], rm[0, 1], rm[0, 2] = c + x * x * t, x * y * t - z * s, x * z * t + y * s
            rm[1, 0], rm[1, 1], rm[1, 2] = y * x * t + z * s, c + y * y * t, y * z * t - x * s
            rm[2, 0], rm[2, 1], rm[2, 2] = z * x * t - y * s, z * y * t + x * s, c + z * z * t
            acc = acc @ rm @ pre[k + 1]
        out[m] = acc


@njit(cache=True)
def _residual_kernel(X, pre, axes, P, V, W, consts, goal, need, ceiling, mean, sigma, landing_sigma, F, XY):
    """Residuals F (M, 8) and predicted landings XY (M, 2) of candidates X (M, 4) (stroke deg, speed m/s):
    the orientation, `physics.landing._return_kernel` and the residual in one compiled call."""
    m = X.shape[0]
    R = np.empty((m, 3, 3))
    _orient_kernel(np.ascontiguousarray(X[:, :3]), pre, axes, R)
    out = np.empty((m, 6))
    _return_packed(P, V, W, R, np.ascontiguousarray(X[:, 3]), consts, out)
    for j in range(m):
        XY[j, 0], XY[j, 1] = out[j, 1], out[j, 2]
        if out[j, 0] > 0.5 and out[j, 5] > 0.5:
            F[j, 0] = (out[j, 1] - goal[0]) / landing_sigma
            F[j, 1] = (out[j, 2] - goal[1]) / landing_sigma
        else:  # the paddle misses it, or it never comes down: far off
            F[j, 0], F[j, 1] = 1e3, 1e3
        z = out[j, 4] if not np.isnan(out[j, 4]) else 0.0
        F[j, 2] = max(0.0, need - z) / landing_sigma
        F[j, 3] = max(0.0, z - ceiling) / landing_sigma
        for c in range(4):
            F[j, 4 + c] = (X[j, c] - mean[c]) / sigma[c]


def _fixed_chain(mount: RobotMount) -> np.ndarray:
    """The rotations between the stroke joints (4 of them, (3, 3)): before the first, between each pair,
    and after the last (to the paddle), with the other joints at Q_REFERENCE's angles."""
    parts, R = [], mount.T_world_base[:3, :3].copy()
    for i in range(6):
        if i in STROKE_JOINTS:
            parts.append(R)
            R = np.eye(3)
        else:
            R = R @ rot(JOINT_AXES[i], float(Q_REFERENCE[i]))
    parts.append(R @ R_LINK6_TOOL0 @ T_TOOL0_PADDLE[:3, :3])
    return np.ascontiguousarray(np.stack(parts))


class StrokePlanner:
    """StrokePolicy: the stroke whose return our model lands on the target (see the module docstring)."""

    latency_s = DECLARED_LATENCY_S
    revise = True

    def __init__(self, config: PlannerConfig | None = None):
        self.config = config or PlannerConfig()
        self.last: Plan | None = None
        self._spin: np.ndarray | None = None  # this shot's incoming spin at the hit, from the bounce
        self._pre = _fixed_chain(self.config.strike.mount)
        self._axes = np.ascontiguousarray(JOINT_AXES[list(STROKE_JOINTS)], np.float64)
        self._bounds = self.config.bounds()
        self._mean, self._sigma = self.config.mean(), self.config.sigma()
        self._ok: tuple[np.ndarray, np.ndarray] | None = None  # the last feasible plan of this shot and its hit point
        self._held: tuple[np.ndarray, np.ndarray] | None = None  # the tilt the reach fallback held, and its hit point
        self._consts = return_constants(self.config.params, self.config.flight_dt_s)
        self._need = C.NET_HEIGHT + self.config.params.ball_radius + self.config.net_margin_m
        self._ball_cache: tuple | None = None

    # -- the model ------------------------------------------------------------------------------------
    def _fly(self, p, v, w, y_hit: float) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(v, w) at the plane y = y_hit and the table bounces on the way, or None if it never gets there."""
        got = fly_to_plane(p, v, w, self.config.params, float(y_hit), -1.0, self.config.flight_dt_s)
        return None if got is None else (got[2], got[3], got[4])

    def incoming(self, positions: np.ndarray, velocities: np.ndarray, count: int, hit_point: np.ndarray,
                 spin: np.ndarray | None = None) -> Incoming:
        """The ball at the hit, from the last `count` filtered states (K, 3) (oldest first, real rows last).

        With a spin estimate (the EKF's) the last state is flown with it. Without one, the spin that
        matters most is the topspin the bounce on the robot's half gives the ball (100-170 rad/s from a
        launcher), and our bounce model predicts it: the last state is flown through the bounce if it is
        still to come; if it has happened, the oldest state from before it is flown through it for the
        spin (and the spin a launcher gave the ball is not known: zero, the prior's mean). Within a
        shot the last spin so found is kept for later calls whose history no longer holds the bounce."""
        hit = np.asarray(hit_point, float)
        P, V = np.asarray(positions, float), np.asarray(velocities, float)
        p, v = P[-1], V[-1]
        if spin is not None:
            got = self._fly(p, v, spin, hit[1])
            if got is None:  # already at the plane: its state as it is
                return Incoming(hit.copy(), v.copy(), np.asarray(spin, float))
            return Incoming(hit.copy(), got[0], got[1])
        got = self._fly(p, v, np.zeros(3), hit[1])
        if got is not None and got[2] > 0:  # the bounce is still to come: this flight has its spin
            self._spin = got[1]
            return Incoming(hit.copy(), got[0], got[1])
        if self._spin is None:
            for i in range(len(P) - max(int(count), 1), len(P) - 1):  # the oldest real state first
                old = self._fly(P[i], V[i], np.zeros(3), hit[1])
                if old is not None and old[2] > 0:
                    self._spin = old[1]
                    break
        w = np.zeros(3) if self._spin is None else self._spin
        got = self._fly(p, v, w, hit[1])
        return Incoming(hit.copy(), v.copy() if got is None else got[0], w if got is None else got[1])

    def landing(self, x: np.ndarray, ball: Incoming) -> dict[str, np.ndarray]:
        """Predicted return of `ball` struck with each of x (M, 3) (stroke deg: the configured swing speed)
        or (M, 4) (stroke deg and swing speed m/s): {"hit", "xy", "t", "z_net", "landed"}
        (`physics.landing.return_landing`)."""
        cfg = self.config
        X = np.atleast_2d(np.asarray(x, np.float64))
        S = np.ascontiguousarray(X[:, :3])
        speed = X[:, 3] if X.shape[1] > 3 else cfg.strike.swing_speed
        R = np.empty((S.shape[0], 3, 3))
        _orient_kernel(S, self._pre, self._axes, R)
        return return_landing(ball.p, ball.v, ball.w, R, speed, cfg.params, cfg.flight_dt_s)

    def _residual(self, X: np.ndarray, ball: Incoming, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(residuals (M, 8), predicted landing (M, 2)) of candidates X (M, 4): [(landing - target) /
        sigma_land (1e3 where the paddle misses or the ball never comes down), the net-clearance
        shortfall / sigma_land, the height over the ceiling / sigma_land, (x - prior mean) / prior sigma],
        compiled (`_residual_kernel`)."""
        cfg = self.config
        X = np.ascontiguousarray(np.atleast_2d(X), dtype=np.float64)
        F, XY = np.empty((X.shape[0], 8)), np.empty((X.shape[0], 2))
        _residual_kernel(X, self._pre, self._axes, *self._ball_arrays(ball), self._consts,
                         np.asarray(target, np.float64), self._need, cfg.net_ceiling_m, self._mean, self._sigma,
                         cfg.landing_sigma_m, F, XY)
        return F, XY

    def _ball_arrays(self, ball: Incoming) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ball as the kernels take it ((1, 3) float64 each), made once per solve."""
        if self._ball_cache is None or self._ball_cache[0] is not ball:
            arrays = tuple(np.ascontiguousarray(np.asarray(a, np.float64).reshape(1, 3))
                           for a in (ball.p, ball.v, ball.w))
            self._ball_cache = (ball, arrays)
        return self._ball_cache[1]

    # -- the solve --------------------------------------------------------------------------------------
    def plan(self, ball: Incoming, target: str | tuple[float, float], start: np.ndarray | None = None) -> Plan:
        """The stroke and swing speed for `ball` and `target` (a region A-D or a point (x, y) m on the
        opponent's half). `start` (4,): where the search begins (the last plan of the shot)."""
        started = time.perf_counter()
        goal = np.asarray(C.TARGETS[target] if isinstance(target, str) else target, float)
        lo, hi = self._bounds
        x, it = self._solve(np.clip(self._mean if start is None else np.asarray(start, float), lo, hi), ball, goal,
                            lo, hi)
        held = self._held is not None and float(np.linalg.norm(ball.p - self._held[1])) < 0.02
        if held:  # this shot's ball was beyond every blend a moment ago: only the answer itself is checked
            feasible = self._strikable(x, ball)
        else:
            feasible, x = self._feasible(x, ball)
        if not feasible:
            # no blend towards the prior's mean reaches the ball either: the reachable face tilt nearest the
            # answer, with the landing solved again by what is left free (the twist and the swing speed).
            # Within a shot the tilt found last is tried first (the ball moves little between re-plans)
            reach = None
            if held:
                assert self._held is not None
                reach = np.r_[self._held[0], x[2:]]
                if not self._strikable(reach, ball):
                    reach = None
            if reach is None:
                reach = self._reach(x, ball)
            if reach is not None:
                self._held = (reach[:2].copy(), np.asarray(ball.p, float).copy())
                held_lo, held_hi = lo.copy(), hi.copy()
                held_lo[:2] = held_hi[:2] = reach[:2]
                y, more = self._solve(reach, ball, goal, held_lo, held_hi)
                it += more
                feasible, x = True, (y if self._strikable(y, ball) else reach)
        L = self.landing(x[None], ball)
        miss = float(np.linalg.norm(L["xy"][0] - goal)) if L["landed"][0] else float("inf")
        plan = Plan(x[:3].copy(), float(x[3]), L["xy"][0], float(L["z_net"][0]), miss, feasible, it,
                    time.perf_counter() - started)
        self.last = plan
        return plan

    def _solve(self, x: np.ndarray, ball: Incoming, goal: np.ndarray, lo: np.ndarray,
               hi: np.ndarray) -> tuple[np.ndarray, int]:
        """Levenberg-Marquardt from x (4,) within [lo, hi] (a variable with lo == hi is held): (x, iterations)."""
        cfg = self.config
        steps = np.diag(np.asarray(cfg.fd_step, float))
        free = hi > lo
        lam = 1e-2
        F, xy = self._residual(x[None], ball, goal)
        f, cost = F[0], float(F[0] @ F[0])
        it = 0
        for step_no in range(1, cfg.iterations + 1):
            it = step_no
            Fd, _ = self._residual(x + steps[free], ball, goal)  # one batch: a candidate per free variable
            J = np.zeros((len(f), 4))
            J[:, free] = (Fd - f).T / np.asarray(cfg.fd_step)[free]
            A, g = J.T @ J, J.T @ f
            improved = False
            while lam < 1e4:  # Levenberg-Marquardt: damp until the step lowers the cost
                dx = -np.linalg.solve(A + lam * np.diag(np.diag(A)) + 1e-12 * np.eye(4), g)
                x_new = np.clip(x + dx, lo, hi)
                F_new, xy_new = self._residual(x_new[None], ball, goal)
                if float(F_new[0] @ F_new[0]) < cost:
                    x, f, xy, cost, lam, improved = x_new, F_new[0], xy_new, float(F_new[0] @ F_new[0]), lam / 3, True
                    break
                lam *= 8
            if not improved or (np.linalg.norm(xy[0] - goal) < cfg.tolerance_m and np.max(np.abs(dx)) < 0.05):
                break
        return x, it

    def _strikable(self, x: np.ndarray, ball: Incoming) -> bool:
        """Whether the arm can strike plan x (4,): the contact pose within the joint limits and the swing
        within the speed limits."""
        cfg = self.config
        try:
            n = stroke_orientation(x[:3], cfg.strike.mount)[:, 2]
            q = contact_pose(ball.p - cfg.params.ball_radius * n, x[:3], cfg.strike.mount)
            qd = swing_velocity(q, cfg.strike.mount, float(x[3]))
        except StrikeInfeasible:
            return False
        return bool(np.all(np.abs(qd) <= np.minimum(QD_MAX, np.asarray(cfg.strike.max_velocity))))

    def _feasible(self, x: np.ndarray, ball: Incoming) -> tuple[bool, np.ndarray]:
        """The plan x (4,), or the nearest blend towards the prior's mean, that the arm can strike
        (`_strikable`). A plan within 2 deg and 0.05 m/s of one already found feasible in this shot, for a
        hit point within 2 cm of that one's, is not checked again (IK costs; reach changes slowly). A stale
        answer is caught when the controller plans with it: an infeasible re-plan leaves the motion in
        force, with its own stroke; before the first swing plan it can cost the shot (not seen in 189
        held-out shots: 5 were unreachable or late with the check at 0.5 deg, 5 with it at 2 deg)."""
        if (self._ok is not None and np.all(np.abs(x - self._ok[0]) <= np.r_[2.0, 2.0, 2.0, 0.05])
                and np.linalg.norm(ball.p - self._ok[1]) < 0.02):
            return True, x
        for k in (1.0, 0.75, 0.5, 0.25, 0.0):
            cand = self._mean + k * (x - self._mean)
            if self._strikable(cand, ball):
                self._ok = (cand.copy(), np.asarray(ball.p, float).copy())
                return True, cand
        return False, x

    def _reach(self, x: np.ndarray, ball: Incoming) -> np.ndarray | None:
        """The plan x (4,) with its face tilt (axes 3 and 5) moved to where the arm reaches the ball and can
        swing: the smallest of REACH_STEPS_DEG at which one of eight directions does (the first of them in
        a fixed order), halved back towards the last step that did not; None if no such tilt is in the box.
        Where the ball is high and wide, the tilt sets how far the arm's reach goes (the twist, axis 6,
        hardly does), so a stroke beyond it is brought back by the tilt alone."""
        lo, hi = self._bounds

        def at(step: float, d: np.ndarray) -> np.ndarray:
            cand = x.copy()
            cand[:2] = np.clip(x[:2] + step * d, lo[:2], hi[:2])
            return cand

        last = 0.0
        for step in REACH_STEPS_DEG:
            for d in _REACH_DIRECTIONS:
                cand = at(step, d)
                if np.allclose(cand[:2], x[:2]) or not self._strikable(cand, ball):
                    continue
                out, a, b = cand, last, step  # the reach's edge lies between a (out) and b (in): halve it
                for _ in range(REACH_BISECTIONS):
                    mid = at(0.5 * (a + b), d)
                    if self._strikable(mid, ball):
                        out, b = mid, 0.5 * (a + b)
                    else:
                        a = 0.5 * (a + b)
                return out  # (not cached as `_ok`: a tilt 1 deg from the reach's edge has no 2 deg of room)
            last = step
        return None

    # -- the StrokePolicy ---------------------------------------------------------------------------------
    def __call__(self, ctx) -> np.ndarray:
        """The stroke (3,) deg and, when the speed is planned, the swing speed: (4,)."""
        if ctx.count < 1:
            return np.full(3, np.nan)
        ball = self.incoming(ctx.positions, ctx.velocities, ctx.count, ctx.hit_point, getattr(ctx, "spin", None))
        last = self.last
        start = None if last is None or not last.feasible else np.r_[last.stroke_deg, last.swing_speed]
        plan = self.plan(ball, ctx.target, start)
        return np.r_[plan.stroke_deg, plan.swing_speed] if self.config.plan_speed else plan.stroke_deg.copy()

    def reset(self, rng=None) -> None:
        """A new shot: forget the last plan (the next solve's start within a shot) and the spin."""
        self.last, self._spin, self._ok, self._held = None, None, None, None

