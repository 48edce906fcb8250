"""A Gymnasium environment: one stroke decision per episode, as the paper's IMPACT makes it.

    import gymnasium as gym
    import spikepingpong.gym  # registers SpikePingpong/Return-v0

    env = gym.make("SpikePingpong/Return-v0", camera="model")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

An episode is one launcher shot through the simulated world (the same world, camera, filter,
predictor, arm and safety layer as `demo` and `eval`). `reset` flies the ball up to the controller's
decision point, the first frame at which it has a hit point to aim at, and returns what a stroke policy
sees there (the observation, and the `StrokeContext` itself as `info["context"]`). `step(action)` plays the
shot with that stroke (three joint angles in degrees for axes 3, 5 and 6, as IMPACT outputs) to its end
and returns minus the landing's distance to the target. The episode always ends after that one step.

How the decision point is reached: the shot is first run until the controller asks for its stroke, and
stopped there; `step` then runs the same shot again from its start with the stroke given. Every draw of
a shot comes from its seed, and a decision's compute time is declared (the controller's ComputeModel), so
the second run reaches the same decision point with the same observation (checked: a difference is an
error). A shot whose ball never gives the controller a hit point (a serve fault, a ball the predictor
places outside the workspace) is no decision for a policy: `reset` draws another one, and says how
many it skipped in `info["redraws"]`.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from spikepingpong import constants as C
from spikepingpong.control.kinematics import Q_MAX, Q_MIN
from spikepingpong.control.strike import DEFAULT_STROKE_DEG
from spikepingpong.perception.ema import HISTORY

ENV_ID = "SpikePingpong/Return-v0"
STROKE_SPREAD_DEG = (10.0, 10.0, 20.0)  # the random-perturbation range of IMPACT's data (DESIGN §7)
# finite bounds of the world frame (m; DESIGN §2): the table's centre on its surface, y towards the
# opponent, z up. Wider than anything a ball in play reaches; observations are clipped to them.
_POS_LOW, _POS_HIGH = np.array([-3.0, -4.0, -1.0]), np.array([3.0, 4.0, 3.0])
_VEL_MAX = 40.0  # m/s: well above the fastest serve
_HIT_TIME_MAX = 3.0  # s from the decision frame
MISS_PENALTY_M = 2.0  # reward -2 for a return that does not land on the opponent's half: worse than any
# landing there (the half's farthest corner is 1.6 m from a target's centre)


class _Decided(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Raised by the probing policy at the decision point: stops the first run of a shot there."""

    def __init__(self, ctx):
        super().__init__("decision point reached")
        self.ctx = ctx


class _EnvStroke:
    """The controller's stroke policy inside the environment: stops the probe run at the decision point,
    then answers the agent's action. It reads the predictor's own filter states (no EKF beside System 1's
    EMA, no trail of states): an agent wrapping a model trained on an EKF's states or on a strided
    context must run the environment with the physics predictor, or use `spikepingpong eval`."""

    latency_s = 0.0  # the agent's own compute is not the simulator's to charge

    def __init__(self) -> None:
        self.action: np.ndarray | None = None  # None: probing
        self.asked: list = []

    def reset(self, rng=None) -> None:
        self.asked = []

    def __call__(self, ctx) -> np.ndarray:
        self.asked.append(ctx)
        if self.action is None:
            raise _Decided(ctx)
        return self.action.copy()


def _box(low, high) -> spaces.Box:
    return spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32)


class ReturnEnv(gymnasium.Env):
    """`SpikePingpong/Return-v0`: return one launcher ball to a target region with one stroke.

    Parameters:
        camera: "model" (the camera model, validated against the rendered path: fast, the default) or
            "rendered" (images through the detector, as `demo`).
        randomise_physics: draw each shot's physics (drag, lift, restitution, friction, rubber) from the
            randomisation ranges, as `eval` does (True), or fly every shot on the default parameters.
        scenario: a launcher or human scenario (`spikepingpong scenarios`).
        predictor: the hit-point predictor whose states and point the observation carries ("system1",
            the paper's; "physics"; "rnn").
        system2: the hit-point correction ("none", "shipped" or a checkpoint), applied by the controller.
        targets: the regions a reset draws from (uniformly); `reset(options={"target": "C"})` fixes one.
        success_radius_m: `info["is_success"]` when the return lands within this of the target's centre.
        miss_penalty_m: the reward (negated) of a return that does not land on the opponent's half.
        session_seed: the world's own seed (its camera calibration); shots are drawn by `reset(seed=...)`.
        max_redraws: shots without a decision point skipped at most, per reset, before it gives up.
    """

    metadata = {"render_modes": []}

    def __init__(self, camera: str = "model", randomise_physics: bool = True, scenario: str = "launcher-center-v0",
                 predictor: str = "system1", system2: str = "none", targets: str = "ABCD",
                 success_radius_m: float = C.SUCCESS_RADII[0], miss_penalty_m: float = MISS_PENALTY_M,
                 session_seed: int = 0, max_redraws: int = 20):
        from spikepingpong.runtime.controller import ControllerConfig
        from spikepingpong.runtime.session import SessionConfig, SessionRunner

        if not (np.isfinite(success_radius_m) and success_radius_m > 0):
            raise ValueError(f"success_radius_m: expected a positive distance in m, got {success_radius_m}")
        if not (np.isfinite(miss_penalty_m) and miss_penalty_m >= 0):
            raise ValueError(f"miss_penalty_m: expected a non-negative distance in m, got {miss_penalty_m}")
        if max_redraws < 0:
            raise ValueError(f"max_redraws: expected >= 0, got {max_redraws}")
        config = SessionConfig(shots=1, seed=int(session_seed), scenario=scenario, targets=targets, stroke="fixed",
                               spike=False, measure_spikes=False, camera=camera, system2=system2,
                               controller=ControllerConfig(predictor=predictor))
        self.config = config
        self.success_radius_m, self.miss_penalty_m = float(success_radius_m), float(miss_penalty_m)
        self.max_redraws = int(max_redraws)
        self._runner = SessionRunner(config)
        if not randomise_physics:
            self._runner.scenario.randomise = None
        self._policy = _EnvStroke()
        self._runner.controller.stroke_policy = self._policy
        self.targets = targets
        k = HISTORY
        pos_lo, pos_hi = np.tile(_POS_LOW, (k, 1)), np.tile(_POS_HIGH, (k, 1))
        self.observation_space = spaces.Dict({
            "ball_positions": _box(pos_lo, pos_hi),  # (K, 3) m, oldest first; rows without a state are 0
            "ball_velocities": _box(np.full((k, 3), -_VEL_MAX), np.full((k, 3), _VEL_MAX)),  # (K, 3) m/s
            "ball_mask": spaces.MultiBinary(k),  # 1 where the row holds a filtered state
            "joints": _box(Q_MIN, Q_MAX),  # (6,) rad, the arm at rest before the stroke
            "hit_point": _box(_POS_LOW, _POS_HIGH),  # (3,) m, the predictor's crossing of the hitting plane
            "hit_time": _box([0.0], [_HIT_TIME_MAX]),  # (1,) s from the decision frame to that crossing
            "goal_region": spaces.MultiBinary(len(C.TARGETS)),  # one-hot over A, B, C, D
            "goal_xy": _box([-C.HALF_WIDTH, 0.0], [C.HALF_WIDTH, C.HALF_LENGTH]),  # (2,) m, the target's centre
        })
        centre, spread = np.asarray(DEFAULT_STROKE_DEG), np.asarray(STROKE_SPREAD_DEG)
        self.action_space = _box(centre - spread, centre + spread)  # deg: axes 3, 5 and 6 at contact
        self._shot: int | None = None
        self._target: str | None = None
        self._ctx = None

    def _observation(self, ctx, target: str) -> dict[str, np.ndarray]:
        def clip(a, space: spaces.Box) -> np.ndarray:
            return np.clip(np.nan_to_num(np.asarray(a, np.float32), nan=0.0), space.low, space.high)

        s = self.observation_space
        names = sorted(C.TARGETS)
        return {
            "ball_positions": clip(ctx.positions, s["ball_positions"]),
            "ball_velocities": clip(ctx.velocities, s["ball_velocities"]),
            "ball_mask": ctx.mask.astype(np.int8),
            "joints": clip(ctx.q, s["joints"]),
            "hit_point": clip(ctx.hit_point, s["hit_point"]),
            "hit_time": clip([ctx.hit_time - ctx.t], s["hit_time"]),
            "goal_region": np.array([n == target for n in names], np.int8),
            "goal_xy": clip(C.TARGETS[target], s["goal_xy"]),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        target = options.get("target")
        if target is None:
            target = self.targets[int(self.np_random.integers(len(self.targets)))]
        if target not in C.TARGETS:
            raise ValueError(f"options['target']: expected one of {sorted(C.TARGETS)}, got {target!r}")
        self._policy.action = None
        for redraws in range(self.max_redraws + 1):
            shot = int(self.np_random.integers(2**31 - 1))
            try:
                self._runner.run_shot(shot, targets=target)
            except _Decided as d:
                self._shot, self._target, self._ctx = shot, target, d.ctx
                info = {"context": d.ctx, "shot": shot, "target": target, "redraws": redraws}
                return self._observation(d.ctx, target), info
        raise RuntimeError(f"reset: {self.max_redraws + 1} shots in a row gave the controller no hit point to aim "
                           f"at (scenario {self.config.scenario!r}); is the scenario reachable by the arm?")

    def step(self, action):
        if self._shot is None or self._target is None:
            raise RuntimeError("step: call reset() first (every episode is one stroke)")
        a = np.asarray(action, float).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected 3 finite angles in degrees, got {np.asarray(action).tolist()}")
        self._policy.action = np.clip(a, self.action_space.low, self.action_space.high)
        try:
            result = self._runner.run_shot(self._shot, targets=self._target)
        finally:
            self._policy.action = None
        first = self._policy.asked[0] if self._policy.asked else None
        if first is None or not (np.array_equal(first.positions, self._ctx.positions)
                                 and first.hit_time == self._ctx.hit_time):
            raise RuntimeError("step: the shot did not reach the decision point reset() observed; the simulation "
                               "is not deterministic under this configuration (a measured compute model?)")
        o = result.outcome
        landed = o.returned and o.distance_m is not None
        reward = -float(o.distance_m) if landed else -self.miss_penalty_m
        success = bool(landed and o.distance_m <= self.success_radius_m)
        info = {"is_success": success, "outcome": o.outcome, "distance_m": o.distance_m if landed else None,
                "landing_xy": None if o.landing_xy is None else np.asarray(o.landing_xy, float),
                "hit": bool(o.hit), "shot": self._shot, "target": self._target, "physics": dict(result.physics),
                "contact_offset_mm": None if o.contact_offset_mm is None else np.asarray(o.contact_offset_mm)}
        obs = self._observation(self._ctx, self._target)
        self._shot = None
        return obs, reward, True, False, info

    def close(self) -> None:
        self._runner.close()
        super().close()


def register() -> None:
    """Register SpikePingpong/Return-v0 with Gymnasium (done on import; harmless to repeat)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="spikepingpong.gym:ReturnEnv")


register()
