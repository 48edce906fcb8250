"""The Fast-Slow controller as one pipeline object, written only against the interfaces.

Per camera frame (`on_frame`): detector -> 3-D point (depth + the calibrated pose) -> the paper's EMA
filter -> System 1's hit point and time -> System 2's correction (a hook; none by default) -> the
stroke (a hook: a fixed default stroke, IMPACT later) -> a strike plan (ruckig, from where the arm is
commanded to be). Per EGM cycle (`on_cycle`): the joint command, sampled from the plan `command_lead_s`
ahead of now, so that the arm, which follows its reference only after a transport delay and a servo
lag, is where the plan wants it at the time the plan wants it.

When to plan: once `min_frames` filtered measurements exist and System 1 calls the crossing hittable.
The strike has two phases. While the hit is more than `swing_s` away, the arm moves time-optimally
to the backswing pose (the stroke's orientation, the face `backswing_m` behind the predicted point
along its normal) and waits there; each new prediction re-aims it. From `swing_s` before the hit the
swing itself is planned: from where the arm is commanded to be, through the hit point at the hit time
with the stroke's swing velocity. Each later frame re-plans the swing (from the plan's own state at
the time the new command takes effect, so the command stream stays smooth) while the hit is more than
`commit_s` away and the predicted point or time moved; after that the plan is kept. Early predictions
(before the ball's bounce) are the least accurate, and a short swing from rest is what can still
follow the late ones. The stroke is chosen once per shot, at the first plan. A shot with no feasible
swing is skipped, never hit late.

It imports neither `sim` nor anything that knows the truth: on hardware the same object runs with a
RealSense camera and the EGM arm.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.arm import ArmState, JointCommand
from spikepingpong.control.strike import (
    DEFAULT_STROKE_DEG,
    READY_Q,
    Move,
    StrikeConfig,
    StrikeInfeasible,
    StrikePlan,
    backswing_pose,
    plan_move,
    plan_strike,
    stroke_orientation,
)
from spikepingpong.interfaces import Frame
from spikepingpong.perception.calibration import Intrinsics
from spikepingpong.perception.detect import ClassicalDetector, Detection, locate
from spikepingpong.perception.ekf import BallEkf, EkfConfig
from spikepingpong.perception.ema import EmaFilter
from spikepingpong.perception.predict import physics_predict
from spikepingpong.perception.system1 import HitPrediction, Workspace, system1_predict

HISTORY = 10  # filtered states System 2 and IMPACT see (DESIGN §6: K = 10)
PREDICTORS = ("system1", "physics")
PHYSICS_STEP_S = 0.05  # s: the physics predictor's step (within 1 um and 1 us of 1 ms steps at the plane, 25x cheaper)


@dataclass(frozen=True)
class StrokeContext:
    """What a stroke policy sees at the decision point: the last K filtered positions and velocities
    (K, 3), the arm's joints (6,) rad, the target region ('A'..'D') and the (corrected) hit point (3,)."""

    positions: np.ndarray
    velocities: np.ndarray
    q: np.ndarray
    target: str
    hit_point: np.ndarray
    hit_time: float


class StrokePolicy(Protocol):
    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        """The stroke: three joint angles (deg) for axes 3, 5 and 6."""
        ...


class HitCorrection(Protocol):
    def __call__(self, positions: np.ndarray, velocities: np.ndarray, hit_point: np.ndarray) -> np.ndarray:
        """System 2: the deviation D (2,) mm, in paddle coordinates (x right, y up as seen looking at the
        face: the frame of the spike camera's contact-offset labels), of where the ball will meet the
        paddle from where System 1 puts it. The paddle is moved by D so that its centre meets the ball."""
        ...


class FixedStroke:
    """The default until IMPACT is trained: one stroke for every ball and target."""

    def __init__(self, stroke_deg=DEFAULT_STROKE_DEG):
        self.stroke = np.asarray(stroke_deg, float)

    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        return self.stroke.copy()


class RandomStroke:
    """IMPACT's data collection: a stroke drawn uniformly around the centre, 15 +- 10, 60 +- 10 and
    0 +- 20 deg (DESIGN §7)."""

    def __init__(self, rng: np.random.Generator, centre=DEFAULT_STROKE_DEG, spread=(10.0, 10.0, 20.0)):
        self.rng, self.centre, self.spread = rng, np.asarray(centre, float), np.asarray(spread, float)

    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        return self.centre + self.rng.uniform(-1.0, 1.0, 3) * self.spread


@dataclass(frozen=True)
class ControllerConfig:
    min_frames: int = 4  # filtered measurements before the first plan
    search_window_px: int = 96  # the detector looks first in this square around the predicted ball (0: never)
    commit_s: float = 0.04  # s before the hit after which the plan is kept
    replan_shift_m: float = 0.002  # re-plan when the predicted point moved this much ...
    replan_shift_s: float = 0.002  # ... or its time this much
    command_lead_s: float = 0.016  # s: the servo's transport delay (12 ms) and its low-pass lag (~4 ms)
    swing_s: float = 0.22  # s before the hit at which the swing starts (it needs 0.12-0.17 s from rest)
    backswing_m: float = 0.03  # m behind the hit point, along the face normal, where the swing starts
    workspace: Workspace = field(default_factory=Workspace)
    strike: StrikeConfig = field(default_factory=StrikeConfig)
    restitution: float = 0.91  # System 1's table restitution (ITTF)
    predictor: str = "system1"  # "system1": the paper's EMA + drag-free Algorithm 1; "physics": EKF + our physics

    def __post_init__(self) -> None:
        if self.predictor not in PREDICTORS:
            raise ValueError(f"predictor: expected one of {PREDICTORS}, got {self.predictor!r}")


@dataclass
class FrameRecord:
    """What the controller made of one frame (for the episode log)."""

    t_exposure: float
    t_arrival: float
    detection: Detection | None
    p_meas: np.ndarray | None
    p_filt: np.ndarray | None
    v_filt: np.ndarray | None
    prediction: HitPrediction | None
    correction_mm: np.ndarray
    planned: bool
    compute_s: float  # s of compute for the frame, planning included
    perceive_s: float  # s of it spent on perception and prediction (detector to the hit prediction)


class Controller:
    def __init__(self, intrinsics: Intrinsics, T_world_cam: np.ndarray, config: ControllerConfig | None = None,
                 detector=None, stroke_policy: StrokePolicy | None = None,
                 correction: HitCorrection | None = None):
        self.intrinsics = intrinsics
        self.T_world_cam = np.asarray(T_world_cam, float)
        self._T_cam_world = np.linalg.inv(self.T_world_cam)
        self.config = config or ControllerConfig()
        self.detector = detector or ClassicalDetector()
        self.stroke_policy = stroke_policy or FixedStroke()
        self.correction = correction
        self.reset(np.asarray(READY_Q), "A")

    def reset(self, q_hold: np.ndarray, target: str) -> None:
        """Start a new shot aimed at region `target`, holding `q_hold` until a plan exists."""
        if target not in C.TARGETS:
            raise ValueError(f"target: expected one of {sorted(C.TARGETS)}, got {target!r}")
        self.target = target
        self.filter: EmaFilter | BallEkf = (EmaFilter(restitution=self.config.restitution)
                                            if self.config.predictor == "system1"
                                            else BallEkf(EkfConfig(step_s=PHYSICS_STEP_S)))
        self._hist: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=HISTORY)
        self.q_hold = np.asarray(q_hold, float).copy()
        self.plan: StrikePlan | None = None
        self.move: Move | None = None  # to the backswing pose, before the swing is planned
        self.stroke: np.ndarray | None = None
        self._stroke_R = np.eye(3)  # R_world_paddle of the chosen stroke
        self.aim: np.ndarray | None = None  # the (corrected) ball centre the plan meets, world m
        self.aim_time: float | None = None
        self.skip_reason: str | None = None
        self.frames: list[FrameRecord] = []
        self.replan_failures: list[str] = []  # re-plans refused (the previous plan was kept)
        self._last_q: np.ndarray = self.q_hold.copy()

    # -- per camera frame ----------------------------------------------------------------------------
    def on_frame(self, frame: Frame, now: float) -> FrameRecord:
        started = time.perf_counter()
        det = self._detect(frame)
        p = locate(det, frame.depth, self.intrinsics, self.T_world_cam) if det is not None else None
        state = self.filter.update(frame.t_exposure, p) if p is not None else None
        pred, corr, planned = None, np.zeros(2), False
        perceived = None
        if state is not None and p is not None:
            self._hist.append((state.p.copy(), state.v.copy()))
            if len(self._hist) >= self.config.min_frames:
                pred = self._predict(state)
                perceived = time.perf_counter()
                if pred.hittable:
                    corr = self._correction(pred)
                    planned = self._maybe_plan(pred, corr, now)
                elif self.plan is None and pred.reason != "moving away from the hitting plane":
                    self.skip_reason = f"unreachable: {pred.reason}"
        end = time.perf_counter()
        rec = FrameRecord(frame.t_exposure, frame.t_arrival, det, p, None if state is None else state.p.copy(),
                          None if state is None else state.v.copy(), pred, corr, planned, end - started,
                          (end if perceived is None else perceived) - started)
        self.frames.append(rec)
        return rec

    def _predict(self, state) -> HitPrediction:
        cfg = self.config
        if cfg.predictor == "system1":
            return system1_predict(state.p, state.v, state.t, restitution=cfg.restitution, workspace=cfg.workspace)
        assert isinstance(self.filter, BallEkf) and self.filter.x is not None
        if (C.HITTING_PLANE_Y - state.p[1]) * state.v[1] <= 0:  # moving away: nothing to fly (as System 1)
            return HitPrediction(np.full(3, np.nan), np.nan, 0, False, "moving away from the hitting plane")
        pred, _, _ = physics_predict(state.t, self.filter.x, None, self.filter.config.params, samples=1,
                                     dt=PHYSICS_STEP_S)
        if pred.hittable and not cfg.workspace.contains(float(pred.point[0]), float(pred.point[2])):
            return HitPrediction(pred.point, pred.time, pred.rebounds, False, "outside the workspace")
        if not pred.hittable:
            return HitPrediction(pred.point, pred.time, 0, False, "moving away from the hitting plane")
        return pred

    def _detect(self, frame: Frame) -> Detection | None:
        """The ball in the frame: first in a window around where the filter expects it (a fraction of
        the image to search), then, if it is not there or nothing is tracked yet, in the whole image."""
        win = self._window(frame.t_exposure, frame.bgr.shape[:2])
        if win is not None:
            u0, v0, u1, v1 = win
            found = self.detector(np.ascontiguousarray(frame.bgr[v0:v1, u0:u1]))
            if found:
                d = found[0]
                return Detection(d.u + u0, d.v + v0, d.radius, d.score)
        found = self.detector(frame.bgr)
        return found[0] if found else None

    def _window(self, t: float, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
        state = self.filter.state
        half = self.config.search_window_px // 2
        if state is None or half <= 0 or not 0 < t - state.t < 0.1:
            return None
        dt = t - state.t
        p = state.p + state.v * dt + 0.5 * np.array([0.0, 0.0, -C.GRAVITY]) * dt * dt
        pc = self._T_cam_world[:3, :3] @ p + self._T_cam_world[:3, 3]
        if pc[2] <= 0.1:
            return None
        u, v, _ = self.intrinsics.K @ (pc / pc[2])
        h, w = shape
        u0, v0 = int(max(0, u - half)), int(max(0, v - half))
        u1, v1 = int(min(w, u + half)), int(min(h, v + half))
        return (u0, v0, u1, v1) if u1 - u0 > 8 and v1 - v0 > 8 else None

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """The last K filtered (positions, velocities), (K, 3) each, padded at the front with the oldest."""
        ps = [h[0] for h in self._hist]
        vs = [h[1] for h in self._hist]
        pad = HISTORY - len(ps)
        return np.array([ps[0]] * pad + ps), np.array([vs[0]] * pad + vs)

    def _correction(self, pred: HitPrediction) -> np.ndarray:
        if self.correction is None:
            return np.zeros(2)
        d = np.asarray(self.correction(*self.history(), pred.point), float).reshape(2)
        if not np.all(np.isfinite(d)):
            return np.zeros(2)  # a model that answers NaN is ignored, never sent on
        return d

    def _maybe_plan(self, pred: HitPrediction, corr_mm: np.ndarray, now: float) -> bool:
        cfg = self.config
        if self.plan is not None and self.plan.t_hit - now < cfg.commit_s:
            return False  # mid-swing: keep it
        if self.stroke is None:
            ps, vs = self.history()
            ctx = StrokeContext(ps, vs, self._last_q.copy(), self.target, pred.point.copy(), pred.time)
            stroke = np.asarray(self.stroke_policy(ctx), float)
            if stroke.shape != (3,) or not np.all(np.isfinite(stroke)):
                raise ValueError(f"stroke policy returned {stroke!r}: expected 3 finite angles in degrees")
            self.stroke = stroke
            self._stroke_R = stroke_orientation(stroke, cfg.strike.mount)
        # System 2's correction moves the aim in the plane of the stroke's face
        R = self._stroke_R
        aim = pred.point + R[:, :2] @ (np.asarray(corr_mm) / 1000.0)
        swing_due = self._swing_due(pred, now)
        if self.aim is not None and self.aim_time is not None and not swing_due:
            if (np.linalg.norm(aim - self.aim) < cfg.replan_shift_m
                    and abs(pred.time - self.aim_time) < cfg.replan_shift_s):
                return False
        n = R[:, 2]
        face_centre = aim - C.BALL_RADIUS * n  # the ball's centre is one radius in front of the face
        t0 = now + cfg.command_lead_s  # the earliest time a new command can act on the arm
        q0, qd0, qdd0 = self._commanded_state(t0)
        try:
            if self.plan is None and not swing_due:
                q_back = backswing_pose(face_centre, self.stroke, cfg.backswing_m, cfg.strike)
                self.move = plan_move(q_back, t_now=t0, q_now=q0, qd_now=qd0, qdd_now=qdd0, config=cfg.strike)
                self.aim, self.aim_time = aim, pred.time
                self.skip_reason = None
                return True
            plan = plan_strike(face_centre, pred.time, self.stroke, t_now=t0, q_now=q0, qd_now=qd0, qdd_now=qdd0,
                               config=cfg.strike)
        except StrikeInfeasible as exc:
            if self.plan is None:
                self.skip_reason = str(exc)
            else:
                self.replan_failures.append(str(exc))
            return False
        self.plan, self.aim, self.aim_time = plan, aim, pred.time
        self.skip_reason = None
        return True

    def _swing_due(self, pred: HitPrediction, now: float) -> bool:
        """Whether the swing (rather than the backswing move) should be planned now."""
        return self.plan is None and pred.time - (now + self.config.command_lead_s) <= self.config.swing_s

    def _commanded_state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the commands put the arm at time t: on the swing, on the backswing move, or at rest."""
        if self.plan is not None:
            return self.plan.at(t)
        if self.move is not None:
            return self.move.at(t)
        return self._last_q, np.zeros(6), np.zeros(6)

    # -- per EGM cycle -------------------------------------------------------------------------------
    def on_cycle(self, state: ArmState, now: float) -> JointCommand:
        """The joint command for this 4 ms cycle."""
        if self.plan is None and self.move is None:
            self._last_q = np.asarray(state.q, float).copy()
            return JointCommand(self.q_hold, np.zeros(6))
        q, qd, _ = self._commanded_state(now + self.config.command_lead_s)
        return JointCommand(q, qd)
