"""The Fast-Slow controller as one pipeline object, written only against the interfaces.

Per camera frame (`on_frame`): detector -> 3-D point (depth + the calibrated pose) -> the paper's EMA
filter -> System 1's hit point and time -> System 2's correction (a hook; none by default: the point's
offset D on the face, and for a model that answers it the hit time's, which moves when the plan meets
the ball) -> the stroke (a hook: a fixed default stroke, IMPACT later) -> a strike plan (ruckig, from where the arm is
commanded to be). Per EGM cycle (`on_cycle`): the joint command, sampled from the plan `command_lead_s`
ahead of now, so that the arm, which follows its reference only after a transport delay and a servo
lag, is where the plan wants it at the time the plan wants it.

When to plan: once `min_frames` filtered measurements exist and System 1 calls the crossing hittable.
The strike has two phases. While the hit is more than `swing_s` away, the arm moves time-optimally
to the backswing pose (the stroke's orientation, the face `backswing_m` behind the predicted point
along its normal) and waits there; each new prediction re-aims it. From `swing_s` before the hit (or
up to `early_swing_s` sooner, where the arm, still moving after a late re-aim, would otherwise not make
the swing in time) the swing itself is planned: from where the arm is commanded to be, through the hit
point at the hit time with the stroke's swing velocity. Each later frame re-plans the swing (from the
plan's own state at the time the new command takes effect, so the command stream stays smooth) while
the hit is more than `commit_s` away and the predicted point or time moved; after that the plan is
kept. Early predictions (before the ball's bounce) are the least accurate, and a short swing from rest
is what can still follow the late ones. The stroke is chosen at the first plan; a policy that revises (the planner,
IMPACT) is asked again at each re-plan until the swing is committed. Where the paddle's centre cannot
be put on the ball (the workspace box is not the arm's exact reach in every orientation), the paddle
meets it off its centre (`reach_shifts_m`). A shot with no feasible swing is skipped, never hit late.

Compute is charged (the simulator's clock does not stop while the controller thinks): a decision
made from a frame at time `now` is ready only at `now + latency`, and the plan it makes starts then,
one command lead later; until then the arm follows the previous decision. The latency is `declared`
(per component, for a named machine: deterministic, the default) or `measured` (this run's own compute
time; on the real-time backends the wall clock charges it anyway). See `ComputeModel`.

It imports neither `sim` nor anything that knows the truth: on hardware the same object runs with a
RealSense camera and the EGM arm.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import StrEnum
from functools import partial
from typing import Protocol

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.arm import ArmState, JointCommand
from spikepingpong.control.chunk import ChunkPlan
from spikepingpong.control.strike import (
    DEFAULT_STROKE_DEG,
    READY_Q,
    CorrectedStrike,
    Move,
    StrikeConfig,
    StrikeInfeasible,
    StrikePlan,
    Unreachable,
    backswing_pose,
    correct_strike,
    plan_move,
    plan_strike,
    stroke_orientation,
    swing_duration,
)
from spikepingpong.interfaces import Frame
from spikepingpong.perception.calibration import Intrinsics, pixel_to_world
from spikepingpong.perception.detect import ClassicalDetector, Detection, locate
from spikepingpong.perception.ekf import PHYSICS_STEP_S, BallEkf, physics_ekf  # (the step: re-exported here)
from spikepingpong.perception.ema import (
    HISTORY,  # K = 10 filtered states for System 2 and IMPACT (DESIGN §6)
    TRAIL,
    EmaFilter,
    context_rows,
)
from spikepingpong.perception.predict import physics_predict
from spikepingpong.perception.system1 import HitPrediction, NoHit, Workspace, system1_predict
from spikepingpong.physics import BallState, EventKind, simulate

PREDICTORS = ("system1", "physics", "rnn")


@dataclass(frozen=True)
class StrokeContext:
    """What a stroke policy (and System 2) sees at the decision point, exactly as recorded in datasets.

    positions, velocities: (K, 3) m, m/s, the last K filtered states the filter *accepted*, oldest
    first. When fewer than K exist, the first K - count rows are zeros and `mask` says which rows are
    real: a model is fed K rows and the mask, never invented states. q: (6,) rad, the joints the arm
    held (measured on the last cycle before any decision of the shot);
    target 'A'..'D'; hit_point (3,) m and hit_time (s) of the predictor (System 1's, uncorrected).
    """

    positions: np.ndarray
    velocities: np.ndarray
    count: int
    q: np.ndarray
    target: str
    hit_point: np.ndarray
    hit_time: float
    t: float  # s: the exposure time of the frame the decision was made on
    spin: np.ndarray | None = None  # (3,) rad/s: the filter's spin estimate, where it has one (the EKF)
    # (H, W, 3) uint8 BGR: the decision frame's colour image, given only to a policy that asks for it
    # (`wants_image`: the vision baselines); not part of the record
    image: np.ndarray | None = None
    # (n, 3) each, oldest first, real rows only: the last n <= perception.ema.TRAIL accepted states, given to
    # a policy whose context spaces its rows apart (`stride` > 1: `strided`); datasets hold every state
    trail_positions: np.ndarray | None = None
    trail_velocities: np.ndarray | None = None
    # the context the stroke policy reads where it is not this one: a policy trained on the EKF's states
    # (`context_filter` "EKF") under an EMA predictor gets the same decision from an EKF run beside the EMA
    # on the same measurements (System 2 keeps reading this one, the EMA's)
    stroke_context: StrokeContext | None = None

    def strided(self, stride: int) -> tuple[np.ndarray, np.ndarray, int]:
        """(positions (K, 3), velocities (K, 3), count): K rows `stride` accepted states apart, ending at the
        newest (`perception.ema.context_rows`, as training reads a dataset), zeros in front where fewer."""
        if stride == 1:
            return self.positions, self.velocities, self.count
        if self.trail_positions is None or self.trail_velocities is None:
            raise ValueError(f"a context of rows {stride} states apart needs the controller's trail of states; "
                             "this context has none")
        k = len(self.positions)
        rows = context_rows(len(self.trail_positions), k, stride)
        ps, vs = np.zeros((k, 3)), np.zeros((k, 3))
        if rows.size:
            ps[k - rows.size:] = self.trail_positions[rows]
            vs[k - rows.size:] = self.trail_velocities[rows]
        return ps, vs, int(rows.size)

    @property
    def mask(self) -> np.ndarray:
        """(K,) bool: the rows that hold real states."""
        return np.arange(len(self.positions)) >= len(self.positions) - self.count

    def as_dict(self, t0: float = 0.0) -> dict:
        """JSON-ready, times relative to t0 (s)."""
        return {"positions": self.positions.tolist(), "velocities": self.velocities.tolist(), "count": self.count,
                "q": self.q.tolist(), "target": self.target, "hit_point": self.hit_point.tolist(),
                "hit_time": self.hit_time - t0, "t": self.t - t0,
                "spin": None if self.spin is None else self.spin.tolist()}


class StrokePolicy(Protocol):
    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        """The stroke: three joint angles (deg) for axes 3, 5 and 6; or four values, the three and the
        swing speed (m/s) at contact, for a policy that chooses it (the planner)."""
        ...


class ChunkPolicy(Protocol):
    """A policy whose action is a chunk of joint targets (ACT, Diffusion Policy): `chunk = True`, and
    `chunk_dt_s` between its rows. Asked once, at the shot's first hittable frame (the demonstrations'
    decision point, where the arm still rests), it answers (rows, 6) rad from that frame's exposure time
    on; the controller plays the chunk back (control.chunk.ChunkPlan) instead of planning a strike."""

    chunk: bool
    chunk_dt_s: float

    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        ...


class HitCorrection(Protocol):
    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        """System 2: the deviation D (2,) mm, in paddle coordinates (x right, y up as seen looking at the
        face: the frame of the spike camera's contact-offset labels), of where the ball will meet the
        paddle from where the predictor puts it (ctx.hit_point). The paddle is moved by D so that its
        centre meets the ball. Or (3,): D and dt (ms), how much later than the predictor's time
        (ctx.hit_time) the ball will cross the hitting plane; the plan meets it then."""
        ...


class SkipKind(StrEnum):
    """Why a shot was not struck (the value is the wording)."""

    UNREACHABLE = "unreachable"  # the predicted crossing is outside the workspace
    INFEASIBLE = "infeasible"  # no strike the arm can make in time, within its limits
    POLICY = "policy"  # the stroke policy gave no usable stroke


@dataclass(frozen=True)
class SkipReason:
    kind: SkipKind
    detail: str

    def __str__(self) -> str:
        return f"{self.kind.value}: {self.detail}"


@dataclass(frozen=True)
class ComputeModel:
    """The latency (s) charged for each part of a frame's work, on the simulated clock.

    `declared` (default): the figures below, the p90 of each part measured by `bench loop` on this
    project's reference machine (2 x86-64 cores; REFERENCE_MACHINE), so that a seed gives the same
    episode on any machine. A policy or a corrector may declare its own `latency_s` (ACT and Diffusion
    Policy take 7-25 ms a decision in the paper); it is added when it is called. `measured`: this run's
    own compute, timed. Either is recorded in summary.json.
    """

    mode: str = "declared"
    perceive_system1_s: float = 0.0009  # detector, 3-D point, EMA filter, System 1
    perceive_physics_s: float = 0.0032  # detector, 3-D point, EKF, physics predictor
    # an EKF update beside the EMA, for a stroke policy that reads its states (its update's p90 timed alone on the
    # reference machine, 0.3-0.45 ms; no bench runs it yet)
    context_ekf_s: float = 0.0004
    # the physics predictor's flight from that EKF's state, for the hit time (`ControllerConfig.side_timing`): its
    # p90 timed alone on the reference machine, 0.29 ms (p99 0.32)
    side_predict_s: float = 0.0004
    plan_s: float = 0.0010  # one strike or backswing plan (IK and ruckig)
    # one late correction of a swing under way (IK, the retreat's ruckig, the swing below sampled every ms):
    # its p90 timed in physics-predictor sessions on the reference machine, 2.0 ms (p50 1.5); `bench loop`
    # reports a correction frame's planning (the failed re-plan and the correction) beside its declared 3 ms
    correct_s: float = 0.0020

    def __post_init__(self) -> None:
        if self.mode not in ("declared", "measured"):
            raise ValueError(f"ComputeModel.mode: expected 'declared' or 'measured', got {self.mode!r}")

    def as_dict(self) -> dict:
        return {"mode": self.mode, "machine": REFERENCE_MACHINE, "perceive_system1_s": self.perceive_system1_s,
                "perceive_physics_s": self.perceive_physics_s, "context_ekf_s": self.context_ekf_s,
                "side_predict_s": self.side_predict_s,
                "plan_s": self.plan_s, "correct_s": self.correct_s}


def _padded(states: list[tuple[np.ndarray, np.ndarray]], k: int = HISTORY) -> tuple[np.ndarray, np.ndarray, int]:
    """(positions (k, 3), velocities (k, 3), count) of the last k of `states` ((p, v), oldest first), zeros
    in front where fewer exist."""
    n = min(len(states), k)
    ps, vs = np.zeros((k, 3)), np.zeros((k, 3))
    if n:
        ps[k - n:] = [h[0] for h in states[-n:]]
        vs[k - n:] = [h[1] for h in states[-n:]]
    return ps, vs, n


def _stacked(states) -> tuple[np.ndarray, np.ndarray]:
    """(positions (n, 3), velocities (n, 3)) of `states` ((p, v), oldest first)."""
    states = list(states)
    return (np.array([h[0] for h in states], float).reshape(-1, 3),
            np.array([h[1] for h in states], float).reshape(-1, 3))


# the slower swings tried, as fractions of the chosen speed, when the first swing cannot reach its speed in time
SWING_FALLBACK_SPEEDS = (0.8, 0.6)

REFERENCE_MACHINE = "2-core x86-64, Python 3.11, numpy (the project's development and CI machine)"


class FixedStroke:
    """The default until IMPACT is trained: one stroke for every ball and target."""

    def __init__(self, stroke_deg=DEFAULT_STROKE_DEG):
        self.stroke = np.asarray(stroke_deg, float)

    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        return self.stroke.copy()


class RandomStroke:
    """IMPACT's data collection: a stroke drawn uniformly around the centre, 15 +- 10, 60 +- 10 and
    0 +- 20 deg (DESIGN §7). `reset(rng)` gives each shot its own stream (the controller calls it with
    the shot's seed), so that one shot can be rerun alone."""

    def __init__(self, rng: np.random.Generator | int | None = None, centre=DEFAULT_STROKE_DEG,
                 spread=(10.0, 10.0, 20.0)):
        self.rng = np.random.default_rng(rng)
        self.centre, self.spread = np.asarray(centre, float), np.asarray(spread, float)

    def reset(self, rng: np.random.Generator | int | None) -> None:
        self.rng = np.random.default_rng(rng)

    def __call__(self, ctx: StrokeContext) -> np.ndarray:
        return self.centre + self.rng.uniform(-1.0, 1.0, 3) * self.spread


@dataclass(frozen=True)
class ControllerConfig:
    min_frames: int = 4  # filtered measurements before the first plan
    search_window_px: int = 96  # the detector looks first in this square around the predicted ball (0: never)
    commit_s: float = 0.04  # s before the hit after which the plan is kept
    # a re-plan the arm cannot make in the time left (mostly from about 110 ms before the hit) moves the
    # swing under way to the new hit point and time instead (`control.strike.correct_strike`), where the
    # joint limits allow; False: the last plan that could be made is kept. None: with the physics predictor
    # only, whose hit point 30-70 ms ahead is about twice as good as at the last plan that can be made
    # (development seed 9300: the contact offset 8.5 -> 6.4 mm with System 2); System 1's late predictions
    # gain nothing from it (12.4 mm either way; IMPACT's returns 87.0 -> 86.0 % within 30 cm)
    late_correction: bool | None = None
    # where an EKF runs beside System 1's EMA (a stroke policy that reads its states), the plans meet the ball at
    # the time the physics predictor gives from that EKF's state for the ball to reach the aim, instead of System
    # 1's time moved by System 2's dt (System 1 and System 2 still place the paddle; System 2 is still asked and
    # its dt recorded): System 1's drag-free, spin-free time is off by a few ms and a ball met 10 ms early or late
    # goes onto the robot's own half or off the table (development seed 9300, the EKF-state IMPACT: the hit time
    # off by 5.2 -> 4.0 ms sd, 87.0 -> 90.2 % within 30 cm). False: System 1 + System 2's time, as the paper
    side_timing: bool = True
    replan_shift_m: float = 0.002  # re-plan when the predicted point moved this much ...
    replan_shift_s: float = 0.002  # ... or its time this much
    command_lead_s: float = 0.016  # s: the servo's transport delay (12 ms) and its low-pass lag (~4 ms)
    swing_s: float = 0.22  # s before the hit at which the swing starts (it needs 0.12-0.17 s from rest)
    # ... or earlier, from swing_s + early_swing_s before the hit, on a frame where the arm's shortest swing
    # from where it is commanded to be needs more than the time left less early_margin_s (about a frame and
    # its compute): a late re-aim of the waiting pose can leave the arm moving fast at swing_s, with less
    # time left than the swing needs, and a ball met by a paddle at rest goes onto the robot's own half.
    # Each such check is charged as a plan. early_swing_s 0: the swing starts at swing_s only.
    early_swing_s: float = 0.08
    early_margin_s: float = 0.05
    backswing_m: float = 0.03  # m behind the hit point, along the face normal, where the swing starts
    workspace: Workspace = field(default_factory=Workspace)
    # a crossing predicted at most this far outside the workspace is met at the workspace's nearest point,
    # off the paddle's centre, rather than skipped: a skipped ball still meets the waiting paddle, which
    # returns it onto the robot's own half (0: skip every crossing outside)
    reach_margin_m: float = 0.05
    # where the contact pose does not exist (the box is not the arm's exact reach in every orientation),
    # the face centre moved this far, in the face's plane, towards the workspace's centre or down, in turn:
    # the ball then meets the paddle off its centre, which returns it; a paddle waiting at rest does not
    reach_shifts_m: tuple[float, ...] = (0.01, 0.02, 0.03)
    strike: StrikeConfig = field(default_factory=StrikeConfig)
    restitution: float = 0.91  # System 1's table restitution (ITTF)
    # s: the largest hit-time correction System 2 may make; an answer beyond it is refused, as a NaN is (System
    # 1's time is up to about 0.25 s early at a shot's first plans, before the bounce)
    max_time_correction_s: float = 0.35
    # "system1": the paper's EMA + drag-free Algorithm 1; "physics": EKF + our physics; "rnn": EMA + the
    # paper's RNN-based baseline (the Controller's `hit_model`)
    predictor: str = "system1"
    compute: ComputeModel = field(default_factory=ComputeModel)

    def __post_init__(self) -> None:
        if self.predictor not in PREDICTORS:
            raise ValueError(f"predictor: expected one of {PREDICTORS}, got {self.predictor!r}")
        if not (self.early_swing_s >= 0 and self.early_margin_s >= 0):
            raise ValueError(f"early_swing_s and early_margin_s: expected >= 0 s, got {self.early_swing_s}, "
                             f"{self.early_margin_s}")
        if not 0 <= self.max_time_correction_s <= 0.5:
            raise ValueError(f"max_time_correction_s: expected 0..0.5 s, got {self.max_time_correction_s}")
        if any(not (0 < d <= 0.05) for d in self.reach_shifts_m):
            raise ValueError(f"reach_shifts_m: expected shifts within (0, 0.05] m (the paddle's face), got "
                             f"{self.reach_shifts_m}")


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
    new_plan: bool  # this frame made a new decision (a backswing move or a swing plan)
    compute_s: float  # s of compute for the frame, planning included (measured)
    perceive_s: float  # s of it spent on perception and prediction (detector to the hit prediction)
    charged_s: float = 0.0  # s the frame's decision waited on the simulated clock (ComputeModel)
    accepted: bool = False  # the filter took the measurement (an outlier or a repeat is not history)
    # mm in the stroke's face (x right, y up): how far the decision made on this frame moved the paddle's
    # centre off the aim, where the aim was out of the arm's reach (ControllerConfig.reach_shifts_m); the
    # ball then meets the face this much off its centre, and a System 2 label adds it back
    reach_shift_mm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    correction_dt_ms: float = 0.0  # ms: System 2's hit-time correction on this frame (zero if not asked)
    # this frame's decision was a late correction of the swing under way (`new_plan` too): the stroke policy's
    # answer on it, if it was asked, was not used (the swing keeps its stroke)
    late_correction: bool = False


class Controller:
    def __init__(self, intrinsics: Intrinsics, T_world_cam: np.ndarray, config: ControllerConfig | None = None,
                 detector=None, stroke_policy: StrokePolicy | None = None,
                 correction: HitCorrection | None = None, hit_model=None):
        self.intrinsics = intrinsics
        self.T_world_cam = np.asarray(T_world_cam, float)
        self._T_cam_world = np.linalg.inv(self.T_world_cam)
        self.config = config or ControllerConfig()
        self.detector = detector or ClassicalDetector()
        self.stroke_policy = stroke_policy or FixedStroke()
        self.correction = correction
        if self.config.predictor == "rnn" and hit_model is None:
            raise ValueError("predictor 'rnn' needs its model: pass hit_model (perception.rnn.RnnHitPredictor)")
        self.hit_model = hit_model
        self.reset(np.asarray(READY_Q), "A")

    def reset(self, q_hold: np.ndarray, target: str, rng: np.random.Generator | int | None = None) -> None:
        """Start a new shot aimed at region `target`, holding `q_hold` until a plan exists. `rng` seeds
        the shot's own random draws (a stroke policy with a `reset`, such as RandomStroke)."""
        if target not in C.TARGETS:
            raise ValueError(f"target: expected one of {sorted(C.TARGETS)}, got {target!r}")
        self.target = target
        self.filter: EmaFilter | BallEkf = (EmaFilter(restitution=self.config.restitution)
                                            if self.config.predictor in ("system1", "rnn")
                                            else physics_ekf())
        reset_policy = getattr(self.stroke_policy, "reset", None)
        if reset_policy is not None:
            reset_policy(rng)
        self._hist: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=HISTORY)
        # a longer trail of the same states, kept only for a policy whose context spaces its rows apart
        self._stride = int(getattr(self.stroke_policy, "stride", 1))
        self._trail: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=TRAIL if self._stride > 1 else 1)
        # an EKF beside the EMA, for a stroke policy trained on the EKF's states (`StrokeContext.stroke_context`)
        self._side: BallEkf | None = None
        if getattr(self.stroke_policy, "context_filter", None) == "EKF" and isinstance(self.filter, EmaFilter):
            self._side = physics_ekf()
        self._side_hist: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=TRAIL if self._stride > 1 else HISTORY)
        self.q_hold = np.asarray(q_hold, float).copy()
        self.plan: StrikePlan | CorrectedStrike | None = None
        self.move: Move | None = None  # to the backswing pose, before the swing is planned
        # every decision (a Move or a StrikePlan) with the time its compute is done: commands follow the
        # latest one that was ready in time
        self._decisions: list[tuple[float, Move | StrikePlan | CorrectedStrike]] = []
        self.stroke: np.ndarray | None = None
        self.swing_speed: float | None = None  # m/s, when the policy chose it (None: the configured one)
        self.revisions = 0  # times a revising policy changed its stroke after the first
        self._stroke_R = np.eye(3)  # R_world_paddle of the chosen stroke
        self.decision: StrokeContext | None = None  # what the stroke policy saw when it chose
        self.decision_frame: int | None = None  # the index of that frame
        self.aim: np.ndarray | None = None  # the (corrected) ball centre the plan meets, world m (the paddle's
        # centre is reach_shift off it where the aim was out of reach)
        self._aim_point: np.ndarray | None = None  # the predictor's (uncorrected) point that aim came from
        self.aim_time: float | None = None  # when the plan meets the ball (the predictor's time + System 2's dt)
        self._aim_own_time: float | None = None  # the predictor's own time it came from (the re-plan test)
        self._time_correction_s = 0.0  # the plan in force's hit-time correction (s; System 2's, or the side EKF's)
        self._system2_dt = 0.0  # System 2's own dt at that plan (s) ...
        self._last_correction_mm = np.zeros(2)  # ... and its last usable offset D (mm)
        self._frame_system2_dt = 0.0  # System 2's dt on the frame being planned
        self.skip_reason: SkipReason | None = None
        self._no_stroke = False  # the policy gave no usable stroke: this shot is skipped, whatever comes
        self.frames: list[FrameRecord] = []
        self.replan_failures: list[str] = []  # re-plans refused (the previous plan was kept, or corrected late)
        self._frame_late = False  # the decision on this frame is a late correction
        self.late_corrections = 0  # re-plans made as late corrections of the swing under way
        self.swing_fallbacks = 0  # first swings planned with a fallback stroke, speed or shift (_plan_swing)
        self.reach_shift = np.zeros(3)  # m: the paddle's centre off the aim in the motion in force (world)
        self._frame_shift = np.zeros(2)  # mm: the shift of the decision made on this frame (face frame)
        self._fallback_aim: np.ndarray | None = None
        self._last_q: np.ndarray = self.q_hold.copy()
        self._charge = 0.0  # s charged so far for the frame being processed (declared mode)
        self._frame_correction = np.zeros(2)  # mm: what System 2 said on this frame (zero if not asked)
        self._frame_dt_ms = 0.0  # ms: its hit-time correction on this frame
        self._started = 0.0
        self._render_s = 0.0

    # -- per camera frame ----------------------------------------------------------------------------
    def on_frame(self, frame: Frame, now: float) -> FrameRecord:
        self._started = started = time.perf_counter()
        self._render_s = 0.0  # s spent drawing this frame's image on demand: not compute (see below)
        self._frame_dt_ms = 0.0  # ms: what System 2 said on this frame, if it is asked (below)
        cm = self.config.compute
        self._charge = cm.perceive_physics_s if self.config.predictor == "physics" else cm.perceive_system1_s
        if frame.ball is not None:  # a camera that measured the ball itself (the camera model)
            b = frame.ball
            ok = b.found and bool(np.all(np.isfinite([b.u, b.v, b.radius, b.z_centre]))) and b.z_centre > 0
            det = Detection(b.u, b.v, b.radius, 1.0) if ok else None  # a non-finite report counts as a miss
            p = pixel_to_world(b.u, b.v, b.z_centre, self.intrinsics, self.T_world_cam) if ok else None
        else:
            det = self._detect(frame)
            p = locate(det, frame.depth, self.intrinsics, self.T_world_cam) if det is not None else None
        state = self.filter.update(frame.t_exposure, p) if p is not None else None
        # only a state that took this measurement is history: an outlier the EKF refused, or a repeat,
        # returns the old state, which must neither enter the history nor trigger a plan
        accepted = state is not None and p is not None and self.filter.accepted
        if self._side is not None and p is not None:
            side = self._side.update(frame.t_exposure, p)
            self._charge += cm.context_ekf_s
            if side is not None and self._side.accepted:
                self._side_hist.append((side.p.copy(), side.v.copy()))
        pred, corr, new_plan = None, np.zeros(2), False
        perceived = None
        n_before = len(self._decisions)
        if accepted and state is not None:
            self._hist.append((state.p.copy(), state.v.copy()))
            if self._stride > 1:
                self._trail.append(self._hist[-1])
            if len(self._hist) >= self.config.min_frames:
                pred = self._predict(state)
                perceived = time.perf_counter()
                if pred.hittable:
                    ctx = self._context(pred, frame.t_exposure)
                    if getattr(self.stroke_policy, "wants_image", False) and self.plan is None:
                        t_render = time.perf_counter()
                        ctx = replace(ctx, image=frame.colour())
                        # a frame drawn on demand (the simulator's camera model) is the simulator's work, not
                        # the controller's: a real camera's frame arrives with its image
                        self._render_s += time.perf_counter() - t_render
                    self._frame_correction = np.zeros(2)
                    self._frame_shift = np.zeros(2)
                    self._frame_late = False
                    new_plan = self._maybe_plan(pred, None, now, ctx)
                    corr = self._frame_correction
                elif self.plan is None and not self._no_stroke and pred.reason != NoHit.MOVING_AWAY:
                    self.skip_reason = SkipReason(SkipKind.UNREACHABLE, pred.reason.value if pred.reason else "")
        end = time.perf_counter()
        charged = self._charge if cm.mode == "declared" else end - started - self._render_s
        if len(self._decisions) > n_before:  # the decision is ready only once its compute is done
            t_plan, decided = self._decisions[-1]
            self._decisions[-1] = (max(t_plan, now + charged), decided)
        rec = FrameRecord(frame.t_exposure, frame.t_arrival, det, p, None if state is None else state.p.copy(),
                          None if state is None else state.v.copy(), pred, corr, new_plan, end - started,
                          (end if perceived is None else perceived) - started, charged, accepted,
                          reach_shift_mm=self._frame_shift.copy() if new_plan else np.zeros(2),
                          correction_dt_ms=self._frame_dt_ms, late_correction=new_plan and self._frame_late)
        self.frames.append(rec)
        return rec

    def _elapsed(self) -> float:
        """s of compute charged so far for this frame: declared, or measured up to now."""
        if self.config.compute.mode == "declared":
            return self._charge
        return time.perf_counter() - self._started - self._render_s

    def _predict(self, state) -> HitPrediction:
        """The predictor's hit point; one just outside the workspace (reach_margin_m) is moved onto its edge."""
        pred = self._predict_raw(state)
        ws, margin = self.config.workspace, self.config.reach_margin_m
        if pred.reason != NoHit.OUTSIDE or margin <= 0 or not np.all(np.isfinite(pred.point)):
            return pred
        x, z = float(pred.point[0]), float(pred.point[2])
        cx, cz = min(max(x, ws.x_min), ws.x_max), min(max(z, ws.z_min), ws.z_max)
        if math.hypot(x - cx, z - cz) > margin:
            return pred
        return HitPrediction(np.array([cx, pred.point[1], cz]), pred.time, pred.rebounds, True, None)

    def _predict_raw(self, state) -> HitPrediction:
        cfg = self.config
        if cfg.predictor == "system1":
            return system1_predict(state.p, state.v, state.t, restitution=cfg.restitution, workspace=cfg.workspace)
        if cfg.predictor == "rnn":
            self._charge += float(getattr(self.hit_model, "latency_s", 0.0))
            ps, vs, n = self.history()
            mask = np.arange(HISTORY) >= HISTORY - n
            return self.hit_model(ps, vs, mask, state.t, state.v)
        assert isinstance(self.filter, BallEkf) and self.filter.x is not None
        if (C.HITTING_PLANE_Y - state.p[1]) * state.v[1] <= 0:  # moving away: nothing to fly (as System 1)
            return HitPrediction(np.full(3, np.nan), np.nan, 0, False, NoHit.MOVING_AWAY)
        pred, _, _ = physics_predict(state.t, self.filter.x, None, self.filter.config.params, samples=1,
                                     dt=PHYSICS_STEP_S)
        if pred.hittable and not cfg.workspace.contains(float(pred.point[0]), float(pred.point[2])):
            return HitPrediction(pred.point, pred.time, pred.rebounds, False, NoHit.OUTSIDE)
        if not pred.hittable:
            return HitPrediction(pred.point, pred.time, 0, False, NoHit.MOVING_AWAY)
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

    def history(self) -> tuple[np.ndarray, np.ndarray, int]:
        """The last K accepted filtered (positions, velocities), (K, 3) each, oldest first, zeros in
        front where fewer than K exist, and how many are real."""
        return _padded(list(self._hist))

    def _context(self, pred: HitPrediction, t: float) -> StrokeContext:
        ps, vs, n = self.history()
        x = getattr(self.filter, "x", None)
        spin = None if x is None else np.asarray(x[6:9], float).copy()
        tp, tv = _stacked(self._trail) if self._stride > 1 else (None, None)
        stroke_ctx = None
        if self._side is not None:  # its accepted states so far, as training reads them (`ekf_replay`), a reset too
            hist = list(self._side_hist)
            sp, sv, m = _padded(hist)
            stp, stv = _stacked(hist) if self._stride > 1 else (None, None)
            side_spin = None if self._side.x is None else np.asarray(self._side.x[6:9], float).copy()
            stroke_ctx = StrokeContext(sp, sv, m, self._last_q.copy(), self.target, pred.point.copy(), pred.time, t,
                                       side_spin, trail_positions=stp, trail_velocities=stv)
        return StrokeContext(ps, vs, n, self._last_q.copy(), self.target, pred.point.copy(), pred.time, t, spin,
                             trail_positions=tp, trail_velocities=tv, stroke_context=stroke_ctx)

    def _correction(self, ctx: StrokeContext) -> tuple[np.ndarray, float]:
        """(D (2,) mm, dt s) from System 2: zeros without one; where its answer is unusable (not finite, not
        2 or 3 values, or dt beyond max_time_correction_s), the last usable answer of the shot (zeros
        before one): a refused answer is never sent on, and a re-plan does not fall back to the
        predictor's own, early time."""
        if self.correction is None:
            return np.zeros(2), 0.0
        self._charge += float(getattr(self.correction, "latency_s", 0.0))
        d = np.asarray(self.correction(ctx), float).reshape(-1)
        dt = float(d[2]) / 1000.0 if d.shape == (3,) else 0.0
        if (d.shape not in ((2,), (3,)) or not np.all(np.isfinite(d))
                or not abs(dt) <= self.config.max_time_correction_s):
            return self._last_correction_mm.copy(), self._system2_dt
        return d[:2].copy(), dt

    def _side_crossing(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        """With `side_timing` and an EKF beside the EMA: (time s, point (3,) m, velocity (3,) m/s) of the hitting-
        plane crossing the physics predictor flies from that EKF's state, charged `ComputeModel.side_predict_s`;
        None where it is off, the EKF has no state, the ball moves away in its view, or it does not cross."""
        side = self._side
        if not self.config.side_timing or side is None or side.x is None:
            return None
        x = side.x
        if (C.HITTING_PLANE_Y - x[1]) * x[4] <= 0:
            return None
        self._charge += self.config.compute.side_predict_s
        r = simulate(BallState(x[None, 0:3], x[None, 3:6], x[None, 6:9]), side.config.params, 2.0, PHYSICS_STEP_S,
                     stop_y=C.HITTING_PLANE_Y, stop_dir=-1.0)
        plane = r.events.of(EventKind.PLANE)
        if not plane.t.size or not np.all(np.isfinite(plane.v_in[0])):
            return None
        return side.t + float(plane.t[0]), plane.p[0].copy(), plane.v_in[0].copy()

    def _side_dt(self, crossing: tuple[float, np.ndarray, np.ndarray] | None, pred: HitPrediction,
                 aim: np.ndarray | None = None, R: np.ndarray | None = None) -> float | None:
        """The side EKF's hit time less `pred`'s (s): when its ball crosses the hitting plane or, given the aim
        (the ball's centre at the contact), the plane through it of the face of orientation R (default: the
        chosen stroke's) (the ball's path straight over those few mm); None without a crossing, or beyond
        `max_time_correction_s`."""
        if crossing is None:
            return None
        t, p, v = crossing
        if aim is not None:
            n = (self._stroke_R if R is None else R)[:, 2]
            closing = float(n @ v)
            if closing < -1e-6:  # the ball comes at the face
                t += float(n @ (aim - p)) / closing
        dt = t - float(pred.time)
        return dt if abs(dt) <= self.config.max_time_correction_s else None

    def _side_time_at(self, crossing: tuple[float, np.ndarray, np.ndarray] | None, own: HitPrediction,
                      default: float, aim: np.ndarray, R: np.ndarray) -> float:
        """When the side EKF's ball reaches `aim` on a face of orientation R (s; `default` without an answer)."""
        d = self._side_dt(crossing, own, aim, R)
        return default if d is None else float(own.time) + d

    @property
    def time_correction_s(self) -> float:
        """The hit-time correction of the plan in force (s; 0 without one): System 2's, or the side EKF's with
        `side_timing`; the plan meets the ball this much after the predictor's time."""
        return self._time_correction_s

    def _retimed(self, pred: HitPrediction, dt: float) -> HitPrediction:
        """The prediction with its time moved by System 2's correction dt (s)."""
        return pred if dt == 0.0 else replace(pred, time=pred.time + dt)

    def _in_face(self, d_mm: np.ndarray, R: np.ndarray, stroke: np.ndarray) -> np.ndarray:
        """_in_stroke_face for another stroke (orientation R)."""
        d = np.asarray(d_mm, float)
        face = getattr(self.correction, "face_stroke_deg", None)
        if face is None or np.allclose(stroke, face, atol=1e-9):
            return d
        R_c = stroke_orientation(face, self.config.strike.mount)
        return R[:, :2].T @ (R_c[:, :2] @ d)

    def _in_stroke_face(self, d_mm: np.ndarray) -> np.ndarray:
        """D (2,) mm re-expressed in the chosen stroke's face frame. A correction whose D is in another
        stroke's face frame (`face_stroke_deg`: System 2 is trained with the fixed stroke) names it; the
        shift of the aim it stands for, R_c[:, :2] D, is kept where it lies in this face's plane."""
        d = np.asarray(d_mm, float)
        face = getattr(self.correction, "face_stroke_deg", None)
        if face is None or self.stroke is None or np.allclose(self.stroke, face, atol=1e-9):
            return d
        R_c = stroke_orientation(face, self.config.strike.mount)
        return self._stroke_R[:, :2].T @ (R_c[:, :2] @ d)

    def _maybe_plan(self, pred: HitPrediction, corr_mm: np.ndarray | None, now: float, ctx: StrokeContext) -> bool:
        """Plan or re-plan from this prediction if due. corr_mm None: ask System 2 (the correction), which
        is therefore called once per plan or re-plan that can still happen, never mid-swing."""
        cfg = self.config
        if getattr(self.stroke_policy, "chunk", False):
            return self._decide_chunk(pred, now, ctx)
        if self.plan is not None and self.plan.t_hit - now < cfg.commit_s:
            return False  # mid-swing: keep it
        if self._no_stroke:
            return False  # this shot has no stroke
        first = self.stroke is None
        if first and not self._choose_stroke(ctx):
            return False
        # with `side_timing`, the side EKF's time for the ball to reach the aim in force (the hitting plane before
        # there is one), as a correction of the predictor's time (None: System 2's dt)
        crossing = self._side_crossing()
        side_dt = self._side_dt(crossing, pred, self.aim)
        # whether the swing is due is judged on the hit time corrected last (System 2 is asked below)
        swing_due = self._swing_due(self._retimed(pred, self._time_correction_s if side_dt is None else side_dt),
                                    now)
        # re-plan only when the predictor's own point or time moved, or the side EKF's time (judged before System
        # 2 is asked, so that it is asked once per plan or re-plan, not on every frame)
        if self._aim_point is not None and self._aim_own_time is not None and not swing_due:
            # (timed by the side EKF, System 1's own time sets nothing: the side EKF's time at the aim is judged)
            time_moved = (abs(pred.time - self._aim_own_time) >= cfg.replan_shift_s if side_dt is None
                          else self.aim_time is None or abs(pred.time + side_dt - self.aim_time) >= cfg.replan_shift_s)
            if np.linalg.norm(pred.point - self._aim_point) < cfg.replan_shift_m and not time_moved:
                return False
        # a policy that revises (the planner) is asked again at each re-plan until the swing is committed;
        # if its new answer is unusable the shot keeps the stroke it has
        kept = (self.stroke, self.swing_speed, self._stroke_R, self.decision, self.decision_frame, self.revisions)
        if not first and getattr(self.stroke_policy, "revise", False):
            self._choose_stroke(ctx, revising=True)
        dt = self._system2_dt
        if corr_mm is None:
            corr_mm, dt = self._correction(ctx)
        self._frame_correction = np.asarray(corr_mm, float)
        self._frame_system2_dt = dt
        self._frame_dt_ms = 1000.0 * dt  # (System 2's own answer, recorded even where the side EKF times the plan)
        own_time = pred.time
        own = pred  # the predictor's own (the side EKF's time is measured from it)
        # System 2's correction moves the aim in the plane of the stroke's face
        R = self._stroke_R
        aim = pred.point + R[:, :2] @ (self._in_stroke_face(corr_mm) / 1000.0)
        if side_dt is not None:  # the side EKF's time the ball reaches that aim, for System 2's dt
            at_aim = self._side_dt(crossing, pred, aim)
            dt = side_dt if at_aim is None else at_aim
        # System 2's dt (or the side EKF's) moves when the plan meets the ball; the point stays where it is
        pred = self._retimed(pred, dt)
        n = R[:, 2]
        face_centre = aim - C.BALL_RADIUS * n  # the ball's centre is one radius in front of the face
        # a fallback stroke's aim (`_plan_swing`) has its own time for the side EKF's ball to reach it
        retime = None if side_dt is None else partial(self._side_time_at, crossing, own, own_time + dt)
        self._charge += cfg.compute.plan_s
        # the earliest time a new command can act on the arm: after this frame's compute (declared, or
        # measured so far plus the declared planning time) and the command lead
        ready, t0 = self._ready(now)
        q0, qd0, qdd0 = self._commanded_state(t0)
        try:
            if self.plan is None and not swing_due:
                q_back, shift = self._reach(
                    lambda c: backswing_pose(c, self.stroke, cfg.backswing_m, cfg.strike), face_centre, R)
                if np.any(shift):  # the shifted attempts were charged: the move starts once they are done
                    ready, t0 = self._ready(now)
                    q0, qd0, qdd0 = self._commanded_state(t0)
                self.move = plan_move(q_back, t_now=t0, q_now=q0, qd_now=qd0, qdd_now=qdd0, config=cfg.strike)
                self._decisions.append((ready, self.move))
                self._set_shift(shift, R)
                self.aim, self.aim_time, self._aim_point = aim, pred.time, pred.point.copy()
                self._aim_own_time, self._time_correction_s = own_time, dt
                self._system2_dt = self._frame_system2_dt
                self._last_correction_mm = np.asarray(corr_mm, float).copy()
                self.skip_reason = None
                return True
            plan, ready = self._plan_swing(pred, corr_mm, face_centre, kept, now, ready, retime)
        except StrikeInfeasible as exc:
            if self.plan is None:
                self.skip_reason = SkipReason(SkipKind.INFEASIBLE, str(exc))
            else:
                self.replan_failures.append(str(exc))
            if self.move is not None or self.plan is not None:  # the motion in force keeps its own stroke
                (self.stroke, self.swing_speed, self._stroke_R, self.decision, self.decision_frame,
                 self.revisions) = kept
            if self.plan is not None and self.late_correction:
                if side_dt is not None and self.aim is not None:
                    # timed by the side EKF: the swing keeps its aim (System 1's late points are no better) and
                    # moves to the time that EKF's ball reaches it, if that moved (else there is nothing to do)
                    if self.aim_time is not None and abs(own_time + side_dt - self.aim_time) < cfg.replan_shift_s:
                        return False
                    # (System 2's answer on this frame is not used: the frame records the correction in force)
                    self._frame_system2_dt, self._frame_correction = self._system2_dt, self._last_correction_mm.copy()
                    return self._correct_late(replace(pred, time=own_time + side_dt), self._last_correction_mm,
                                              own_time, side_dt, now, aim=self.aim)
                return self._correct_late(pred, corr_mm, own_time, dt, now)
            return False
        if self._fallback_aim is not None:  # the swing was planned with a fallback stroke: its own aim (and time)
            aim, self._fallback_aim = self._fallback_aim, None
            if retime is not None:
                pred, dt = replace(pred, time=plan.t_hit), plan.t_hit - own_time
        self._adopt(plan, aim, pred, own_time, dt, corr_mm, ready)
        return True

    def _adopt(self, plan: StrikePlan | CorrectedStrike, aim: np.ndarray, pred: HitPrediction, own_time: float,
               dt: float, corr_mm: np.ndarray, ready: float) -> None:
        """The swing `plan` (for `aim`, from `pred`, System 2's `corr_mm` and `dt`) becomes the motion once
        ready: a plan or re-plan, or a late correction."""
        self.plan, self.aim, self.aim_time, self._aim_point = plan, aim, pred.time, pred.point.copy()
        self._aim_own_time, self._time_correction_s = own_time, dt
        self._system2_dt = self._frame_system2_dt
        self._last_correction_mm = np.asarray(corr_mm, float).copy()
        self._decisions.append((ready, plan))
        self.skip_reason = None

    @property
    def late_correction(self) -> bool:
        """Whether re-plans the arm cannot make become late corrections (ControllerConfig.late_correction)."""
        lc = self.config.late_correction
        return self.config.predictor == "physics" if lc is None else bool(lc)

    def _correct_late(self, pred: HitPrediction, corr_mm: np.ndarray, own_time: float, dt: float,
                      now: float, aim: np.ndarray | None = None) -> bool:
        """A re-plan the arm could not make: move the swing under way to this prediction instead (to `aim` if
        given, else the prediction's point moved by System 2's `corr_mm`, at pred.time), with the stroke and
        speed it has (`correct_strike`), charged `ComputeModel.correct_s` on top of the failed re-plan's;
        False where the limits refuse it."""
        cfg = self.config
        R = self._stroke_R
        if aim is None:
            aim = pred.point + R[:, :2] @ (self._in_stroke_face(corr_mm) / 1000.0)
        aim = np.asarray(aim, float).copy()
        self._charge += cfg.compute.correct_s
        ready, t0 = self._ready(now, cfg.compute.correct_s)
        base = self._active(t0)
        if not isinstance(base, StrikePlan | CorrectedStrike):
            return False
        try:
            # (the paddle's centre keeps the shift off the aim the swing was planned with, if any)
            plan = correct_strike(base, aim - C.BALL_RADIUS * R[:, 2] + self.reach_shift, pred.time, self.stroke,
                                  t_now=t0, config=cfg.strike, swing_speed=self.swing_speed)
        except StrikeInfeasible as exc:
            self.replan_failures.append(f"late correction: {exc}")
            return False
        self.late_corrections += 1
        self._frame_late = True
        self._set_shift(self.reach_shift, R)  # the frame records the shift the corrected swing keeps
        self._adopt(plan, aim, pred, own_time, dt, corr_mm, ready)
        return True

    def _decide_chunk(self, pred: HitPrediction, now: float, ctx: StrokeContext) -> bool:
        """A chunk policy's one decision: its chunk becomes the motion once its compute is done (on_frame
        sets the ready time); until then the arm holds. An unusable answer skips the shot."""
        if self.plan is not None or self._no_stroke:
            return False
        self._charge += float(getattr(self.stroke_policy, "latency_s", 0.0))
        try:
            rows = np.asarray(self.stroke_policy(ctx), float)
            # the rows are the commands of the cycles at ctx.t + j dt, as recorded; the controller samples its
            # motion a command lead ahead of each cycle (on_cycle), so the playback starts that lead later
            dt = float(getattr(self.stroke_policy, "chunk_dt_s", 0.0))  # a ChunkPolicy names its rows' spacing
            plan = ChunkPlan(ctx.t + self.config.command_lead_s, rows, dt, pred.time)
        except (ValueError, TypeError, RuntimeError) as exc:  # RuntimeError: a torch model that failed
            self.skip_reason = SkipReason(SkipKind.POLICY, f"the chunk policy gave no usable chunk ({exc})")
            self._no_stroke = True
            return False
        self.plan = plan  # type: ignore[assignment]  # played back like a strike plan (at, t_end, t_hit)
        self.decision, self.decision_frame = replace(ctx, image=None), len(self.frames)
        self.aim, self.aim_time, self._aim_point = pred.point.copy(), pred.time, pred.point.copy()
        self._aim_own_time = pred.time
        self._decisions.append((now, plan))  # type: ignore[arg-type]
        self.skip_reason = None
        return True

    def _plan_swing(self, pred: HitPrediction, corr_mm: np.ndarray, face_centre: np.ndarray, kept: tuple,
                    now: float, ready: float, retime: Callable[[np.ndarray, np.ndarray], float] | None = None
                    ) -> tuple[StrikePlan, float]:
        """(the strike for this prediction, when it is ready) with the chosen stroke; when the shot's first
        swing cannot be made that way (most often: no time to reach the swing speed from the waiting pose),
        where it was out of reach the face centre moved in the face's plane (`reach_shifts_m`: an
        off-centre contact), then the stroke the waiting pose was planned with (if a revision changed it),
        then slower swings (SWING_FALLBACK_SPEEDS). Each attempt is charged as a plan and starts when its
        own compute is done: an off-centre, weaker or older stroke is better than a ball met by a paddle at
        rest, which returns it onto the robot's own half. Raises the first StrikeInfeasible when none works.
        retime(aim, R): the hit time for another stroke's aim (the side EKF's), else pred.time for every one."""
        cfg = self.config
        self._fallback_aim = None
        t0 = ready + cfg.command_lead_s
        q0, qd0, qdd0 = self._commanded_state(t0)
        try:
            plan = plan_strike(face_centre, pred.time, self.stroke, t_now=t0, q_now=q0, qd_now=qd0, qdd_now=qdd0,
                               config=cfg.strike, swing_speed=self.swing_speed)
            self._set_shift(np.zeros(3), self._stroke_R)
            return plan, ready
        except StrikeInfeasible as first:
            error = first
        stroke_now = np.asarray(self.stroke, float)
        if isinstance(error, Unreachable):
            # out of reach at the paddle's centre: meet the ball off the centre, the same stroke and speed (a
            # re-plan too: that weakens nothing)
            for shift in self._shifts(face_centre, self._stroke_R):
                self._charge += cfg.compute.plan_s
                ready, t0 = self._ready(now)
                q0, qd0, qdd0 = self._commanded_state(t0)
                try:
                    plan = plan_strike(face_centre + shift, pred.time, stroke_now, t_now=t0, q_now=q0, qd_now=qd0,
                                       qdd_now=qdd0, config=cfg.strike, swing_speed=self.swing_speed)
                except StrikeInfeasible:
                    continue
                self._set_shift(shift, self._stroke_R)
                self.swing_fallbacks += self.plan is None
                return plan, ready
        if self.plan is not None or self.move is None:  # a re-plan keeps its swing; no waiting pose: skip
            raise error
        options: list[tuple[np.ndarray, float | None, np.ndarray, bool]] = []
        if kept[0] is not None and not (np.allclose(kept[0], stroke_now) and kept[1] == self.swing_speed):
            options.append((kept[0], kept[1], kept[2], True))
        if not isinstance(error, Unreachable):  # a slower swing of the same stroke reaches no farther
            base = cfg.strike.swing_speed if self.swing_speed is None else self.swing_speed
            options += [(stroke_now, base * f, self._stroke_R, False) for f in SWING_FALLBACK_SPEEDS]
        for stroke, speed, R, older in options:
            self._charge += cfg.compute.plan_s
            # this attempt acts only once it is computed: from the compute charged so far
            ready, t0 = self._ready(now)
            q0, qd0, qdd0 = self._commanded_state(t0)
            aim = pred.point + R[:, :2] @ (self._in_face(corr_mm, R, stroke) / 1000.0)
            t_hit = pred.time if retime is None else retime(aim, R)
            try:
                plan = plan_strike(aim - C.BALL_RADIUS * R[:, 2], t_hit, stroke, t_now=t0, q_now=q0, qd_now=qd0,
                                   qdd_now=qdd0, config=cfg.strike, swing_speed=speed)
            except StrikeInfeasible:
                continue
            self.stroke, self.swing_speed, self._stroke_R = np.asarray(stroke, float).copy(), speed, R
            if older:  # the stroke is the one chosen before this revision: so is what it was chosen from
                self.decision, self.decision_frame, self.revisions = kept[3], kept[4], kept[5]
            self._fallback_aim = aim
            self._set_shift(np.zeros(3), R)
            self.swing_fallbacks += 1
            return plan, ready
        raise error

    def _ready(self, now: float, attempt_s: float | None = None) -> tuple[float, float]:
        """(when an attempt whose compute is charged so far is ready, the time its plan starts: a command
        lead later). attempt_s: in measured mode, the attempt's own time still to come (default: a plan's)."""
        cfg = self.config
        ahead = cfg.compute.plan_s if attempt_s is None else attempt_s
        ready = now + (self._elapsed() if cfg.compute.mode == "declared" else self._elapsed() + ahead)
        return ready, ready + cfg.command_lead_s

    def _set_shift(self, shift: np.ndarray, R: np.ndarray) -> None:
        """The paddle's centre is `shift` (3,) m off the aim in the decision made now (R: its face)."""
        self.reach_shift = np.asarray(shift, float).copy()
        self._frame_shift = 1000.0 * (R[:, :2].T @ self.reach_shift)

    def _choose_stroke(self, ctx: StrokeContext, revising: bool = False) -> bool:
        """Ask the stroke policy; False (and, at the first ask, the shot skipped) if its answer is unusable."""
        self._charge += float(getattr(self.stroke_policy, "latency_s", 0.0))
        stroke = np.asarray(self.stroke_policy(ctx.stroke_context or ctx), float).reshape(-1)
        speed = float(stroke[3]) if stroke.shape == (4,) else None
        bad = stroke.shape not in ((3,), (4,)) or not np.all(np.isfinite(stroke))
        if not bad and speed is not None and not 0 < speed < 5:
            bad = True
        if bad:
            if not revising:
                self.skip_reason = SkipReason(SkipKind.POLICY, f"the stroke policy returned {stroke.tolist()}: "
                                                               "expected 3 finite angles in degrees (and, "
                                                               "optionally, a swing speed in 0..5 m/s)")
                self._no_stroke = True
            return False
        changed = self.stroke is None or not np.allclose(stroke[:3], self.stroke) or speed != self.swing_speed
        self.stroke, self.swing_speed = stroke[:3].copy(), speed
        self.decision, self.decision_frame = ctx.stroke_context or ctx, len(self.frames)
        self._stroke_R = stroke_orientation(self.stroke, self.config.strike.mount)
        self.revisions += revising and changed
        return True

    def _swing_due(self, pred: HitPrediction, now: float) -> bool:
        """Whether the swing (rather than the backswing move) should be planned now: from `swing_s` before
        the hit, or earlier (`early_swing_s`) if the shortest swing from where the arm is commanded to be
        would not fit in the time left a frame from now (ControllerConfig)."""
        cfg = self.config
        if self.plan is not None:
            return False
        left = pred.time - (now + cfg.command_lead_s)
        if left <= cfg.swing_s:
            return True
        if left > cfg.swing_s + cfg.early_swing_s or self.move is None or self.aim is None or self.stroke is None:
            return False
        self._charge += cfg.compute.plan_s  # the check is a swing plan's IK and time-optimal motion
        _, t0 = self._ready(now)
        q0, qd0, qdd0 = self._commanded_state(t0)
        # the waiting pose's aim, moved with the prediction (System 2 is not asked for a check), and its
        # face centre where the waiting pose has it (off the aim if that was out of reach)
        aim = self.aim + (pred.point - self._aim_point) if self._aim_point is not None else self.aim
        centre = aim - C.BALL_RADIUS * self._stroke_R[:, 2] + self.reach_shift
        try:
            need = swing_duration(centre, self.stroke, q_now=q0, qd_now=qd0, qdd_now=qdd0, config=cfg.strike,
                                  swing_speed=self.swing_speed)
        except StrikeInfeasible:
            return False  # the swing, when due, finds its own way (or its fallbacks)
        return need > pred.time - t0 - cfg.early_margin_s

    def _inward(self, face_centre: np.ndarray, R: np.ndarray) -> list[np.ndarray]:
        """Unit directions (3,) in the face's plane (R_world_paddle R) to move an unreachable face centre:
        towards the workspace's centre, and down (the arm's reach ends lower than the box's top in most
        orientations, so a centre too high is reached lower). A direction within about 8 deg of one
        already listed is left out."""
        ws = self.config.workspace
        n = R[:, 2]
        out: list[np.ndarray] = []
        for d in (np.array([(ws.x_min + ws.x_max) / 2 - face_centre[0], 0.0,
                            (ws.z_min + ws.z_max) / 2 - face_centre[2]]), np.array([0.0, 0.0, -1.0])):
            d = d - n * float(n @ d)
            norm = float(np.linalg.norm(d))
            if norm > 1e-9 and all(float(u @ d) / norm < 0.99 for u in out):
                out.append(d / norm)
        return out

    def _reach(self, fn: Callable[[np.ndarray], np.ndarray], face_centre: np.ndarray,
               R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(fn(face centre), the shift (3,) m it needed): fn at face_centre, or, where that is out of reach
        (Unreachable), at face centres moved `reach_shifts_m` in the face's plane (`_inward`), each
        attempt charged as a plan (fn must not depend on the time: the caller plans the motion after). Raises
        the first Unreachable if none is reached."""
        try:
            return fn(face_centre), np.zeros(3)
        except Unreachable as first:
            error = first
        for shift in self._shifts(face_centre, R):
            self._charge += self.config.compute.plan_s
            try:
                return fn(face_centre + shift), shift
            except Unreachable:
                continue
        raise error

    def _shifts(self, face_centre: np.ndarray, R: np.ndarray) -> list[np.ndarray]:
        """The shifts (3,) m of an unreachable face centre to try, smallest first."""
        dirs = self._inward(face_centre, R)
        return [d * u for d in self.config.reach_shifts_m for u in dirs]

    @property
    def face_normal(self) -> np.ndarray:
        """(3,) the planned paddle face's normal at contact (world)."""
        return self._stroke_R[:, 2].copy()

    def _active(self, t: float) -> Move | StrikePlan | CorrectedStrike | None:
        """The decision the commands follow at sample time t: the latest one ready a command lead before."""
        lead = self.config.command_lead_s
        for ready, decided in reversed(self._decisions):
            if ready + lead <= t + 1e-12:
                return decided
        return None

    def _commanded_state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the commands put the arm at time t: on the swing, on the backswing move, or at rest."""
        decided = self._active(t)
        if decided is not None:
            return decided.at(t)
        return self._last_q, np.zeros(6), np.zeros(6)

    # -- per EGM cycle -------------------------------------------------------------------------------
    def on_cycle(self, state: ArmState, now: float) -> JointCommand:
        """The joint command for this 4 ms cycle."""
        t = now + self.config.command_lead_s
        decided = self._active(t)
        if decided is None:
            self._last_q = np.asarray(state.q, float).copy()
            return JointCommand(self.q_hold, np.zeros(6))
        q, qd, _ = decided.at(t)
        return JointCommand(q, qd)
