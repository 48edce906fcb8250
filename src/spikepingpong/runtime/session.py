"""A session: N shots of a scenario through the world and the controller, on one backend, with the
metrics, the spike-camera labels and (optionally) every episode recorded to a dataset.

Each shot is seeded on its own (from the session seed and its index): the shot, its physics, the
camera's noise, the landing camera and the spike sensor. The same seed gives the same session, and
one shot can be rerun alone.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.kinematics import fk_paddle
from spikepingpong.eval.metrics import ShotOutcome, by_region, classify, summarise
from spikepingpong.physics import BallState, RandomisationRanges
from spikepingpong.runtime.controller import Controller, ControllerConfig, FixedStroke, RandomStroke
from spikepingpong.runtime.loop import BACKENDS, EgmRig, EpisodeRun, run_episode_egm, run_episode_sim
from spikepingpong.sim import make_scenario
from spikepingpong.sim.camera import RgbdCamera, calibrated_camera
from spikepingpong.sim.landing import LandingCamera
from spikepingpong.sim.world import SPIKE_TRIGGERS, SpikeCameraConfig, WorldConfig

CAMERAS = ("rendered", "model")
# s: how often a session's recorder lists its staged episodes in the dataset's tables (rewritten whole each
# time, 0.08 s at 4,800 episodes; listing every episode made a long collection's appends grow with it)
LIST_EVERY_S = 2.0
STROKE_POLICIES = ("fixed", "random", "planner", "impact", "impact-per-region", "impact-planner", "impact-hindsight",
                   "impact-hindsight-ekf", "act", "act-vision", "dp", "dp-vision")
JOINTS = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]
FEATURE_NAMES = {
    "observation.state": JOINTS, "observation.velocity": JOINTS, "action": JOINTS, "action.velocity": JOINTS,
    "observation.ball": ["x", "y", "z", "vx", "vy", "vz"], "observation.hit": ["x", "z", "time_to_hit"],
    "truth.ball": ["x", "y", "z", "vx", "vy", "vz"], "truth.paddle": ["x", "y", "z", "nx", "ny", "nz"],
}


@dataclass(frozen=True)
class SessionConfig:
    shots: int = 50
    seed: int = 0
    scenario: str = "launcher-center-v0"
    backend: str = "sim"
    targets: str = "ABCD"  # aimed at in turn
    spike: bool = True  # record the spike camera's window around each contact ...
    measure_spikes: bool = True  # ... and measure the contact offset in it (System 2's label)
    spike_trigger: str = "measured"  # the spike window around the measured contact, or "predicted" (sim/world.py)
    # the stroke policy: "fixed", "random" (IMPACT's random-perturbation strokes), "planner" (the model-based
    # planner), "impact" / "impact-per-region" / "impact-planner" / "impact-hindsight" / "impact-hindsight-ekf" (the
    # shipped IMPACT models: the paper's, its per-region ablation, the one the planner taught, the paper's relabelled
    # in hindsight, the same on an EKF's states beside System 1's EMA) or a path
    stroke: str = "fixed"
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    first: int = 0  # the index of the first shot: shots first .. first + shots - 1 (any one can be rerun alone)
    system2: str = "none"  # System 2: "shipped" (the packaged model for the predictor), "none", or a checkpoint
    rnn: str = "shipped"  # the RNN hit predictor's checkpoint, for predictor "rnn"
    camera: str = "rendered"  # "rendered" frames through the detector, or the camera "model" (sim/camera_model.py)
    camera_model: str = "shipped"  # the camera model's file, for camera "model"
    # record each frame's colour image, downscaled to (width, height) px (datasets: the vision baselines'
    # input); None: no images. Needs the rendered camera (the camera model draws none).
    image_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.shots < 1:
            raise ValueError(f"shots: expected at least 1, got {self.shots}")
        if self.first < 0:
            raise ValueError(f"first: expected a shot index >= 0, got {self.first}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {self.backend!r}")
        if self.spike_trigger not in SPIKE_TRIGGERS:
            raise ValueError(f"spike_trigger: expected one of {SPIKE_TRIGGERS}, got {self.spike_trigger!r}")
        if not self.targets or any(t not in C.TARGETS for t in self.targets):
            raise ValueError(f"targets: expected letters from {''.join(C.TARGET_NAMES)}, got {self.targets!r}")
        if self.camera not in CAMERAS:
            raise ValueError(f"camera: expected one of {CAMERAS}, got {self.camera!r}")
        if self.image_size is not None:
            from spikepingpong.data.images import validate_size

            object.__setattr__(self, "image_size", validate_size(self.image_size))
            if self.camera != "rendered":
                raise ValueError(f"image_size: images come from the rendered camera; camera {self.camera!r} "
                                 "draws none (record images with camera 'rendered')")
        if self.stroke not in STROKE_POLICIES and not self.stroke.endswith(".npz"):
            raise ValueError(f"stroke: expected one of {STROKE_POLICIES} or a policy checkpoint (.npz: IMPACT, ACT "
                             f"or DP), got {self.stroke!r}")


@dataclass
class ShotResult:
    index: int
    label: str
    run: EpisodeRun
    outcome: ShotOutcome
    spike: dict | None  # the contact measured in the spike recording, beside the truth
    physics: dict
    launch: BallState
    calibration_rms_px: float | None = None  # the session camera's calibration, the same for every shot
    camera: dict | None = None  # the controller's camera: intrinsics and calibrated pose (a replay's needs)


@dataclass
class SessionResult:
    config: SessionConfig
    shots: list[ShotResult]
    summary: dict
    calibration_rms_px: float


WARM_UP_SHOTS = 3  # sim-egm: shots played on the simulated clock before the first, until one meets the paddle


def _episode_seed(seed: int, index: int | None, stream: int) -> np.random.Generator:
    """The generator of one stream of shot `index` (None: the session's own streams)."""
    return np.random.default_rng([seed, 0 if index is None else index + 1, stream])


def _measure_spikes(run: EpisodeRun) -> dict | None:
    from spikepingpong.spike.measure import measure_contact

    rec, c = run.world.spike, run.world.contact
    if c is None:
        return None
    if rec is None:  # a contact the triggered window never saw
        return {"ok": False, "reason": run.world.spike_missed or "the spike camera was not triggered",
                "truth_mm": c.offset_mm.tolist(), "measured_mm": None, "in_window": False, "camera": None}
    m = measure_contact(rec.spikes, rec.f_px, rec.principal)
    out = {"ok": bool(m.ok), "reason": m.reason, "truth_mm": c.offset_mm.tolist(),
           "measured_mm": m.offset_mm.tolist() if m.ok else None, "in_window": rec.contact_in_window,
           "camera": rec.camera}
    if m.ok:
        out["error_mm"] = (m.offset_mm - c.offset_mm).tolist()
    return out


class SessionRunner:
    """Everything a session sets up once (the calibrated camera, the controller and its models, the
    sim-egm rig), and `run_shot(i)`: shot i of the session, drawn from its own seeds. A Dask worker
    keeps one of these per configuration, so that its shots cost what they would in one process."""

    def __init__(self, config: SessionConfig, detector=None):
        self.config = config
        self.scenario = make_scenario(config.scenario)
        self.camera = RgbdCamera(rng=_episode_seed(config.seed, None, 0))
        # the controller's pose comes from the rendered ArUco board either way
        self.intr, self.T_world_cam, self.calibration_rms_px = calibrated_camera(self.camera)
        self.camera_info = {"K": self.intr.K.tolist(), "dist": np.asarray(self.intr.dist, float).tolist(),
                            "width": int(self.intr.width), "height": int(self.intr.height),
                            "T_world_cam": np.asarray(self.T_world_cam, float).tolist()}
        if config.camera == "model":
            from spikepingpong.sim.camera_model import SHIPPED, CameraErrorModel, ModelCamera

            path = SHIPPED if config.camera_model == "shipped" else Path(config.camera_model)
            self.camera = ModelCamera(CameraErrorModel.load(path), self.camera.config, self.camera.rng)
        # in real time the ball is flown ahead 10 ms at a time, so that no tick carries a long block
        self.world_cfg = WorldConfig(spike=SpikeCameraConfig(enabled=config.spike, trigger=config.spike_trigger),
                                     block_steps=10 if config.backend == "sim-egm" else 100)
        # a vision policy under the camera model gets its decision frame rendered on demand (Frame.render),
        # which the real-time backend cannot afford inside its 4 ms cycle
        policy = make_policy(config.stroke, config.controller)
        if getattr(policy, "wants_image", False) and config.camera == "model" and config.backend == "sim-egm":
            raise ValueError(f"stroke {config.stroke!r}: a vision policy under camera 'model' has its decision frame "
                             "rendered on demand, too slow for the real-time sim-egm loop; use camera 'rendered'")
        from spikepingpong.perception.system2 import load_correction

        # refuses a mismatched model here (another K or predictor)
        correction = load_correction(config.system2, config.controller.predictor)
        hit_model = None
        if config.controller.predictor == "rnn":
            from spikepingpong.perception.rnn import SHIPPED, RnnHitPredictor

            path = SHIPPED if config.rnn == "shipped" else config.rnn
            if not Path(path).is_file():
                raise ValueError(f"predictor 'rnn': no model at {path}; train one with 'spikepingpong train rnn'")
            hit_model = RnnHitPredictor(path, config.controller.workspace)
        self.controller = Controller(self.intr, self.T_world_cam, config.controller, detector=detector,
                                     stroke_policy=policy, correction=correction, hit_model=hit_model)
        if config.backend == "sim-egm":
            self._warm_up(detector)
        if config.backend == "sim-egm" and config.camera == "rendered":  # real time: frames drawn elsewhere
            from spikepingpong.sim.render_process import AsyncCamera

            # started (and waited for) before the rig and the first episode
            self.camera = AsyncCamera(self.camera, pool_seed=int(_episode_seed(config.seed, None, 5).integers(2**31)))
        try:
            self.rig = EgmRig() if config.backend == "sim-egm" else None
        except BaseException:
            if hasattr(self.camera, "close"):
                self.camera.close()
            raise

    def _warm_up(self, detector=None) -> int:
        """Shots on the simulated clock, thrown away, before the real-time loop's first: the compiled
        kernels the loop calls are loaded from numba's cache (or compiled) here, not inside a 1 ms tick,
        where each first call cost 15-35 ms and made most of the first shot's late ticks. Until one shot
        met the paddle (the strike's planning, the contact, the spike window), at most WARM_UP_SHOTS.
        They have a controller and a camera of their own and draw from streams of their own, so the
        session's shots are what they would be without them. Returns how many were played."""
        import copy

        config = self.config
        own = self.controller
        camera = copy.deepcopy(self.camera)
        for k in range(WARM_UP_SHOTS):
            # the shot, the camera, the landing camera, the policy: four numbers seed each, so no session stream
            shot_rng, camera.rng, landing_rng, policy_rng = (np.random.default_rng([config.seed, 0, 7 + j, k])
                                                             for j in range(4))
            batch = self.scenario.shots(1, shot_rng)
            params = self.scenario.physics(shot_rng)
            controller = Controller(self.intr, self.T_world_cam, config.controller,
                                    detector=copy.deepcopy(detector), stroke_policy=copy.deepcopy(own.stroke_policy),
                                    correction=own.correction, hit_model=own.hit_model)
            run = run_episode_sim(batch.state, params, controller, config.targets[k % len(config.targets)], camera,
                                  LandingCamera(rng=landing_rng), self.world_cfg, rng=policy_rng)
            if run.world.contact is not None:
                break
        return k + 1

    def run_shot(self, i: int, targets: str | None = None) -> ShotResult:
        """Shot i (0-based) of the session: everything it draws comes from the session seed and i. `targets`:
        the asking run's (its fingerprint leaves them out, so a worker's runner may have served another run)."""
        config, camera = self.config, self.camera
        targets = config.targets if targets is None else targets
        rng = _episode_seed(config.seed, i, 0)
        batch = self.scenario.shots(1, rng)
        params = self.scenario.physics(rng)
        camera.rng = _episode_seed(config.seed, i, 2)
        if hasattr(camera, "render_rng"):  # the camera model's on-demand images: a stream of their own
            camera.render_rng = _episode_seed(config.seed, i, 6)
        landing = LandingCamera(rng=_episode_seed(config.seed, i, 3))
        target = targets[i % len(targets)]
        spike_seed = int(_episode_seed(config.seed, i, 4).integers(2**31))
        policy_rng = _episode_seed(config.seed, i, 1)  # the stroke policy's draws: this shot's own
        if self.rig is None:
            run = run_episode_sim(batch.state, params, self.controller, target, camera, landing, self.world_cfg,
                                  spike_seed, rng=policy_rng, image_size=config.image_size)
        else:
            run = run_episode_egm(self.rig, batch.state, params, self.controller, target, camera, landing,
                                  self.world_cfg, spike_seed, rng=policy_rng, image_size=config.image_size)
        c = run.world.contact
        outcome = classify(target, run.swing_planned, None if c is None else c.t,
                           None if c is None else c.offset_mm, run.world.events, served=run.crossing is not None)
        spike = _measure_spikes(run) if config.measure_spikes else None
        return ShotResult(i, batch.labels[0], run, outcome, spike, RandomisationRanges().drawn(params), batch.state,
                          self.calibration_rms_px, self.camera_info)

    def close(self) -> None:
        if self.rig is not None:
            self.rig.close()
            self.rig = None
        if hasattr(self.camera, "close"):  # the renderer process
            self.camera.close()


def slim(shot: ShotResult, keep_spikes: bool = False) -> ShotResult:
    """The shot without its live objects (the camera and its renderer, the arm, the joint reader) and,
    unless `keep_spikes`, without the spike recording (megabytes; its measurement stays in `spike`): what
    a worker sends back and a session keeps. Everything the summary, the plots and the GIF read remains."""
    w = shot.run.world
    w.camera = None
    w.arm = None
    w._joints = None
    if not keep_spikes:
        w.spike = None
    return shot


def run_session(config: SessionConfig, progress: Callable[[int, ShotResult], None] | None = None,
                recorder: DatasetRecorder | None = None, detector=None, *, executor=None,
                pending=None, resume: bool = False, keep_spikes: bool = False) -> SessionResult:
    """Run the session; `progress(i, shot)` after each shot (in the order they finish), `recorder` (from
    `make_recorder`) to store every episode, in shot order; `detector` replaces the classical ball detector
    (for example a LearnedDetector with other weights).

    executor: where the shots run (`parallel.open_executor`: a Dask cluster); None runs them here, one after
    another. pending: the folder that keeps this run's finished shots until the run completes, so that a
    run cut short resumes (`resume=True`) where it stopped, or a `parallel.PendingRun` already opened on
    it; a recorder keeps them in its dataset's own. Each shot
    draws everything from its own seed, so the results do not depend on where, or in which order, the shots
    ran. keep_spikes keeps each shot's spike recording in memory (megabytes a shot)."""
    from spikepingpong.runtime import parallel

    started = time.perf_counter()
    if recorder is not None and not isinstance(recorder, DatasetRecorder):
        raise TypeError(f"recorder: expected a DatasetRecorder (make_recorder), got {type(recorder).__name__}; to "
                        "store shots yourself, call it on the session's shots (run_session(..., keep_spikes=True))")
    if recorder is not None and pending is None:
        pending = recorder.root / parallel.PENDING
    opened_here = pending is not None and not isinstance(pending, parallel.PendingRun)
    store = parallel.PendingRun.open(pending, config, detector, resume) if opened_here else pending
    try:
        if recorder is not None:
            recorder.check_unchanged()  # under the run's lock: nobody appended since the recorder opened
        return _run(config, progress, recorder, detector, executor, store, keep_spikes, started)
    except BaseException:
        if opened_here and store is not None and not store.has_finished_shots():
            store.complete()  # nothing finished: nothing to resume, so the next run starts afresh
        raise
    finally:
        if store is not None:
            store.release()


def _run(config, progress, recorder, detector, executor, store, keep_spikes, started) -> SessionResult:
    from spikepingpong.runtime import parallel

    indices = list(range(config.first, config.first + config.shots))
    results: dict[int, ShotResult] = {} if store is None else store.finished(indices, config.targets)
    appended = set() if recorder is None else recorder.recorded(config.seed)
    order = iter(indices)
    nxt = next(order, None)

    def accept(shot: ShotResult) -> None:
        nonlocal nxt
        results[shot.index] = shot
        while nxt is not None and nxt in results:  # the dataset grows in shot order, whatever finishes first
            if recorder is not None and nxt not in appended:
                recorder.append_staged(store.folder(nxt), results[nxt])
            nxt = next(order, None)

    todo = [i for i in indices if i not in results]
    record_meta = None if recorder is None else recorder.extra_meta
    stage = None if store is None else store.root
    # sim-egm runs on the wall clock with its own renderer process and fake controller: one at a time, here
    ex = executor if executor is not None and config.backend != "sim-egm" else parallel.InProcess()
    try:
        for i in sorted(results):  # finished before the run was cut short
            accept(results[i])
            if progress is not None:
                progress(i, results[i])
        with contextlib.closing(ex.run_shots(config, todo, detector, stage, record_meta, keep_spikes)) as finished:
            for shot in finished:
                accept(shot)
                if progress is not None:
                    progress(shot.index, shot)
    except BaseException as exc:
        # a stop lists what was appended since the last listing (LIST_EVERY_S) on its way out; if that fails
        # too, the first error is the one raised (the pending folder keeps those shots for --resume)
        if recorder is not None:
            try:
                recorder.writer.write_meta_if_stale()
            except Exception as second:  # reported on the first error, which propagates
                exc.add_note(f"the episodes appended since the last listing were not listed ({second}); "
                             "--resume lists them")
        raise
    if recorder is not None:  # the last listing; and a run stopped after its last listing, then resumed
        recorder.writer.write_meta_if_stale()
    shots = [results[i] for i in indices]
    rms = shots[0].calibration_rms_px if shots and shots[0].calibration_rms_px is not None else float("nan")
    summary = session_summary(config, shots, rms, time.perf_counter() - started)
    if store is not None:
        store.complete()
    return SessionResult(config, shots, summary, rms)


def make_policy(spec: str, controller: ControllerConfig):
    """The stroke policy named by SessionConfig.stroke."""
    if spec == "fixed":
        return FixedStroke()
    if spec == "random":
        return RandomStroke()
    if spec == "planner":
        from spikepingpong.control.planner import PlannerConfig, StrokePlanner

        return StrokePlanner(PlannerConfig(strike=controller.strike))
    from spikepingpong.models import chunk_policy

    if spec in chunk_policy.SHIPPED or (spec.endswith(".npz") and chunk_policy.is_chunk_checkpoint(spec)):
        return chunk_policy.load_policy(spec, controller.predictor)  # ACT or Diffusion Policy
    from spikepingpong.perception.impact import load_policy

    return load_policy(spec, controller.predictor)


def _pct(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q)) if len(a) else None


# the columns of an episode's frame table: the index columns and FEATURE_NAMES' (episode_tables)
RECORDED_FEATURES = {"timestamp", "frame_index", "episode_index", "index", "task_index", *FEATURE_NAMES}

# the summary's measured wall-clock figures: the only ones that differ between two runs of one seed
MEASURED_KEYS = ("timing", "wall_time_s")


def seeded_part(summary: dict) -> dict:
    """The summary less its measured wall-clock figures (MEASURED_KEYS): a function of the seed alone."""
    return {k: v for k, v in summary.items() if k not in MEASURED_KEYS}


def session_summary(config: SessionConfig, shots: list[ShotResult], rms: float, wall_s: float) -> dict:
    from spikepingpong.runtime.runs import code_version

    outcomes = [s.outcome for s in shots]
    summary = {"job": "session", "scenario": config.scenario, "backend": config.backend, "shots": len(shots),
               "seed": config.seed, "stroke": config.stroke, "system2": config.system2,
               "code_version": code_version()}
    summary.update(summarise(outcomes))
    summary["by_target"] = by_region(outcomes)
    # System 1's aim error: the committed aim point against the true crossing of the hitting plane
    aim = np.array([1000 * (s.run.aim - s.run.crossing[1])[[0, 2]] for s in shots
                    if s.run.aim is not None and s.run.crossing is not None]).reshape(-1, 2)
    summary["aim_error_mm"] = {"n": len(aim), "mae_lateral": float(np.abs(aim[:, 0]).mean()) if len(aim) else None,
                               "mae_vertical": float(np.abs(aim[:, 1]).mean()) if len(aim) else None,
                               "mean_norm": float(np.linalg.norm(aim, axis=1).mean()) if len(aim) else None}
    spikes = [s.spike for s in shots if s.spike is not None]
    err = np.array([sp["error_mm"] for sp in spikes if sp["ok"]]).reshape(-1, 2)
    summary["spike_labels"] = {"contacts": len(spikes), "recorded": sum(sp["camera"] is not None for sp in spikes),
                               "missed_window": sum(not sp["in_window"] for sp in spikes), "measured": len(err),
                               "within_1mm": int(np.sum(np.abs(err).max(axis=1) <= 1.0)) if len(err) else 0,
                               "mae_mm": np.abs(err).mean(0).tolist() if len(err) else None,
                               "not_measured": [sp["reason"] for sp in spikes if not sp["ok"]]}
    landing_err = np.array([1000 * np.linalg.norm(s.run.world.landing.xy - s.outcome.landing_xy) for s in shots
                            if s.run.world.landing is not None and s.outcome.landing_xy is not None])
    summary["landing_camera_error_mm"] = {"n": len(landing_err), "median": _pct(landing_err, 50)}
    frame_s = np.concatenate([np.asarray(s.run.timing.frame_s) for s in shots]) * 1000
    cycle_s = np.concatenate([np.asarray(s.run.timing.cycle_s) for s in shots]) * 1000
    sim_s = sum(s.run.timing.sim_s for s in shots)
    loop_wall = sum(s.run.timing.wall_s for s in shots)
    # what a decision waited for on the simulated clock (the controller's ComputeModel)
    charged = np.array([f.charged_s for s in shots for f in s.run.frames if f.new_plan]) * 1000
    summary["compute"] = {**config.controller.compute.as_dict(),
                          "charged_per_decision_ms": {"p50": _pct(charged, 50), "p99": _pct(charged, 99)}}
    summary["timing"] = {
        "frame_compute_ms": {"p50": _pct(frame_s, 50), "p99": _pct(frame_s, 99)},
        "cycle_compute_ms": {"p50": _pct(cycle_s, 50), "p99": _pct(cycle_s, 99)},
        "frame_overruns": sum(s.run.timing.frame_overruns for s in shots),
        "cycle_overruns": sum(s.run.timing.cycle_overruns for s in shots),
        "late_ticks": sum(s.run.timing.late_ticks for s in shots),
        "simulated_s": sim_s, "loop_wall_s": loop_wall,
        "real_time_factor": sim_s / loop_wall if loop_wall > 0 else None,
    }
    summary["safety"] = {k: sum(s.run.safety[k] for s in shots) for k in shots[0].run.safety} if shots else {}
    summary["wall_time_s"] = wall_s
    summary["per_shot"] = [shot_row(s) for s in shots]
    return summary


def _list(a) -> list | None:
    if a is None:
        return None
    a = np.asarray(a, float)
    return [None if not np.isfinite(x) else float(x) for x in a.reshape(-1)]


def shot_row(s: ShotResult) -> dict:
    """One shot's line of summary.json (and of the dataset's episode table).

    What the controller knew, decided and measured is at the top level, with the evaluation's labels
    (`outcome`, `hit`: judged from the truth, as the landing and spike cameras would see them);
    everything only the simulator knows (the launch state, the randomised physics, the true crossing,
    contact and landing, the spike label's truth and error) is under "truth", so that nobody trains on it
    by mistake."""
    r, w = s.run, s.run.world
    c = w.contact
    spike = None if s.spike is None else {k: s.spike.get(k) for k in ("ok", "reason", "measured_mm", "camera")}
    return {
        "shot": s.index, "setting": s.label, "target": r.target, "outcome": s.outcome.outcome,
        "swing_planned": r.swing_planned, "skip_reason": None if r.skip_reason is None else str(r.skip_reason),
        "skip_kind": None if r.skip_reason is None else r.skip_reason.kind.value, "hit": c is not None,
        "stroke_deg": _list(r.stroke), "swing_speed_mps": r.swing_speed, "stroke_revisions": r.revisions,
        "aim_m": _list(r.aim), "aim_time_s": r.aim_time,
        "landing_measured_xy_m": None if w.landing is None else _list(w.landing.xy),
        "spike": spike, "frames": len(r.frames), "plans": sum(f.new_plan for f in r.frames),
        "late_corrections": sum(f.late_correction for f in r.frames),
        # the frame the stroke was chosen on, and exactly what the policy saw there (System 2's and
        # IMPACT's inputs at deployment); times relative to the launch
        "decision_frame": r.decision_frame,
        "decision": None if r.decision is None else r.decision.as_dict(w.t_launch),
        "truth": {
            "crossing_m": None if r.crossing is None else _list(r.crossing[1]),
            "crossing_time_s": None if r.crossing is None else r.crossing[0],
            "contact_time_s": None if c is None else c.t, "contact_m": None if c is None else _list(c.p_ball),
            "contact_offset_mm": None if c is None else _list(c.offset_mm),
            "landing_xy_m": _list(s.outcome.landing_xy), "distance_to_target_m": s.outcome.distance_m,
            "spike_offset_mm": None if s.spike is None else s.spike.get("truth_mm"),
            "spike_error_mm": None if s.spike is None else s.spike.get("error_mm"),
            "spike_in_window": None if s.spike is None else s.spike.get("in_window"),
            "launch_p": _list(s.launch.p[0]), "launch_v": _list(s.launch.v[0]), "launch_w": _list(s.launch.w[0]),
            "physics": s.physics,
        },
    }


# -- recording ------------------------------------------------------------------------------------------
def episode_tables(s: ShotResult) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    """(frames at 250 Hz, measurements per camera frame, episode metadata) of one shot."""
    r, w = s.run, s.run.world
    t = np.asarray(r.cycles.t)
    t0 = t[0] if len(t) else 0.0
    # what the controller knew at each cycle: the latest frame that had arrived
    arrivals = np.array([f.t_arrival for f in r.frames])
    known = np.searchsorted(arrivals, t + 1e-9, side="right") - 1
    ball = np.full((len(t), 6), np.nan, np.float32)
    hit = np.full((len(t), 3), np.nan, np.float32)
    for j, k in enumerate(known):
        if k < 0:
            continue
        f = r.frames[k]
        if f.p_filt is not None and f.v_filt is not None:
            ball[j, :3], ball[j, 3:] = f.p_filt, f.v_filt
        if f.prediction is not None and f.prediction.hittable:
            hit[j] = (f.prediction.point[0], f.prediction.point[2], f.prediction.time - t[j])
    tt, pp, vv = w.truth_arrays()
    truth = np.full((len(t), 6), np.nan, np.float32)
    if len(tt) >= 2:
        inside = (t >= tt[0]) & (t <= tt[-1])
        for a in range(3):
            truth[inside, a] = np.interp(t[inside], tt, pp[:, a])
            truth[inside, 3 + a] = np.interp(t[inside], tt, vv[:, a])
    poses = [fk_paddle(q, w.config.mount) for q in r.cycles.q_true]  # the arm's true joints, not the measured
    paddle = np.array([(*T[:3, 3], *T[:3, 2]) for T in poses], np.float32).reshape(-1, 6)
    frames = {
        "timestamp": t - t0,
        "observation.state": np.asarray(r.cycles.q, np.float32).reshape(-1, 6),
        "observation.velocity": np.asarray(r.cycles.qd, np.float32).reshape(-1, 6),
        "action": np.asarray(r.cycles.cmd_q, np.float32).reshape(-1, 6),
        "action.velocity": np.asarray(r.cycles.cmd_qd, np.float32).reshape(-1, 6),
        "observation.ball": ball, "observation.hit": hit, "truth.ball": truth, "truth.paddle": paddle,
    }  # no measured wall-clock time: a recorded episode is a function of its seeds alone (summary.json has it)
    if r.images is not None:  # each row: the latest frame that had arrived (0: none yet, a black image)
        from spikepingpong.data.images import IMAGE_KEY, ImageColumn, black

        if len(r.images.jpegs) != len(r.frames):
            raise RuntimeError(f"{len(r.images.jpegs)} images for {len(r.frames)} frames: the episode's images "
                               "are not the controller's frames")
        frames[IMAGE_KEY] = ImageColumn([black(r.images.size), *r.images.jpegs], known + 1, r.images.size)
    nan3 = np.full(3, np.nan)
    meas = {
        "t_exposure": np.array([f.t_exposure for f in r.frames]) - t0,
        "t_arrival": arrivals - t0,
        "detected": np.array([f.detection is not None for f in r.frames], bool),
        "pixel": np.array([(f.detection.u, f.detection.v, f.detection.radius) if f.detection else nan3
                           for f in r.frames]).reshape(-1, 3),
        "p_measured": np.array([f.p_meas if f.p_meas is not None else nan3 for f in r.frames]).reshape(-1, 3),
        "p_filtered": np.array([f.p_filt if f.p_filt is not None else nan3 for f in r.frames]).reshape(-1, 3),
        "v_filtered": np.array([f.v_filt if f.v_filt is not None else nan3 for f in r.frames]).reshape(-1, 3),
        "hit_point": np.array([f.prediction.point if f.prediction is not None else nan3
                               for f in r.frames]).reshape(-1, 3),
        "hit_time": np.array([f.prediction.time - t0 if f.prediction is not None else np.nan for f in r.frames]),
        "hittable": np.array([bool(f.prediction is not None and f.prediction.hittable) for f in r.frames], bool),
        "correction_mm": np.array([f.correction_mm for f in r.frames]).reshape(-1, 2),
        "correction_dt_ms": np.array([f.correction_dt_ms for f in r.frames], float),  # System 2's hit-time shift
        # the paddle's centre off the aim, in the face frame, where the aim was out of reach (FrameRecord)
        "reach_shift_mm": np.array([f.reach_shift_mm for f in r.frames]).reshape(-1, 2),
        "new_plan": np.array([f.new_plan for f in r.frames], bool),
        # the frame's plan was a late correction of the swing under way (its stroke policy's answer unused)
        "late_correction": np.array([f.late_correction for f in r.frames], bool),
        "accepted": np.array([f.accepted for f in r.frames], bool),
        "charged_s": np.array([f.charged_s for f in r.frames]),  # the simulated clock's latency, not measured
        "truth.p": np.array([w.ball_at(f.t_exposure) if w.ball_at(f.t_exposure) is not None else nan3
                             for f in r.frames]).reshape(-1, 3),
    }
    row = shot_row(s)
    row["camera_calibration"] = s.camera  # what a replay of the measurements needs (cameras/replay.py)
    truth = row.pop("truth")
    for k in ("crossing_time_s", "contact_time_s"):  # times relative to the episode's start
        if truth.get(k) is not None:
            truth[k] = float(truth[k]) - float(t0)
    if row.get("aim_time_s") is not None:
        row["aim_time_s"] = float(row["aim_time_s"]) - float(t0)
    meta = {k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in row.items()}
    # spike_trigger, how the spike window was chosen, is a label's provenance: the predicted trigger keeps
    # only the contacts the controller timed well
    sp = w.config.spike
    meta.update({"scenario_label": s.label, "t_start_s": float(t0), "launch_time_s": float(w.t_launch - t0),
                 "safety": json.dumps(r.safety), "truth": json.dumps(truth),
                 "spike_trigger": sp.trigger if sp.enabled else None})
    return frames, meas, meta


def _spike_side(s: ShotResult) -> dict | None:
    rec = s.run.world.spike
    if rec is None:
        return None
    return {"height": int(rec.spikes.shape[1]), "width": int(rec.spikes.shape[2]), "rate_hz": rec.rate_hz,
            "t0_s": rec.t0 - float(s.run.cycles.t[0] if s.run.cycles.t else 0.0), "f_px": rec.f_px,
            "principal_px": list(rec.principal), "roi_origin_px": list(rec.roi_origin), "camera": rec.camera,
            "T_world_cam": rec.T_world_cam.tolist(), "bayer": "bggr",
            "truth_offset_mm": _list(s.run.world.contact.offset_mm) if s.run.world.contact else None}


def stage_episode(s: ShotResult, folder: Path, extra_meta: dict) -> None:
    """A finished episode's files, written by whoever ran the shot (a worker) into `folder`: its tables
    (episode.npz), its spike window (spikes.dat and its sidecar) and, last, episode.json. The dataset's
    driver appends it (`DatasetRecorder.append_staged`), in shot order."""
    import io as _io

    from spikepingpong.atomic import atomic_write_bytes, atomic_write_json, json_safe

    frames, meas, meta = episode_tables(s)
    meta.update(extra_meta)
    folder.mkdir(parents=True, exist_ok=True)
    from spikepingpong.data.images import ImageColumn

    buf = _io.BytesIO()
    arrays = {f"meas/{k}": v for k, v in meas.items()}
    for k, v in frames.items():
        arrays.update(v.to_arrays(f"images/{k}") if isinstance(v, ImageColumn) else {f"frames/{k}": v})
    np.savez(buf, **arrays)
    atomic_write_bytes(folder / "episode.npz", buf.getvalue())
    side = _spike_side(s)
    if side is not None:
        from spikepingpong.spike.io import write_dat

        atomic_write_json(folder / "spikes.json", json_safe(side))
        write_dat(folder / "spikes.dat", s.run.world.spike.spikes)
    atomic_write_json(folder / "episode.json", json_safe({"task": f"return the ball to region {s.run.target}",
                                                           "meta": meta, "spikes": side is not None}))


class DatasetRecorder:
    """Appends every shot of a session to the dataset at `root` (the spike window beside it); each
    episode row names the hit predictor and the System 2 model that ran (what a label corrects) and the
    stroke policy (what a demonstration teaches). Opening it checks the folder (a folder it would harm is
    refused). `recorder(shot)` writes a shot held in memory (with its spike recording); a session run
    through `run_session` has its workers stage each episode and appends it with `append_staged`."""

    def __init__(self, root: Path | str, scenario: str, seed: int, predictor: str = "system1",
                 system2: str = "none", policy: str = "fixed", camera: str = "rendered",
                 image_size: tuple[int, int] | None = None):
        from spikepingpong.data.dataset import DatasetError, EpisodeWriter
        from spikepingpong.data.images import IMAGE_KEY

        self.root = Path(root)
        # staged episodes are listed at most every LIST_EVERY_S and when the run ends (their pending store keeps
        # them until the run completes, so a kill in between loses none for a command with --resume, such as
        # collect; demo --record, which has none, can lose the last 2 s); one held in memory is listed at once
        self.writer = EpisodeWriter(root, fps=250, names=FEATURE_NAMES, list_every_s=LIST_EVERY_S)
        have = self.writer.features
        want = RECORDED_FEATURES | ({IMAGE_KEY} if image_size is not None else set())
        if have is not None and set(have) - {IMAGE_KEY} == RECORDED_FEATURES and set(have) != want:
            raise DatasetError(f"{self.root}: recorded {'with' if IMAGE_KEY in have else 'without'} camera images; "
                               f"this run {'records' if image_size is not None else 'does not record'} them: "
                               + ("add --images" if IMAGE_KEY in have else "record into a new folder"))
        if have is not None and set(have) != want:
            extra, missing = sorted(set(have) - want), sorted(want - set(have))
            raise DatasetError(f"{self.root}: recorded with features {extra or '-'} that this version does not "
                               f"write and without {missing or '-'} (an older version's dataset): record into a "
                               "new folder")
        if have is not None and image_size is not None:
            shape = [image_size[1], image_size[0], 3]
            if self.writer.features[IMAGE_KEY]["shape"] != shape:
                raise DatasetError(f"{self.root}: its images are {self.writer.features[IMAGE_KEY]['shape']} "
                                   f"(height, width, channels), not {shape}: record with the same --image-size")
        from spikepingpong.version import code_version

        self.extra_meta = {"scenario": scenario, "session_seed": seed, "predictor": predictor, "system2": system2,
                           "policy": policy, "camera": camera, "code_version": code_version()}

    def check_unchanged(self) -> None:
        """Refuse to go on if another writer appended to the dataset since this recorder opened it."""
        from spikepingpong.data.dataset import DatasetError, EpisodeDataset

        if (self.root / "meta" / "info.json").exists() and len(EpisodeDataset(self.root)) != self.writer.total_episodes:
            raise DatasetError(f"{self.root}: another run appended episodes since this one opened the dataset; "
                               "run it again")

    def recorded(self, seed: int) -> set[int]:
        """The shots of session seed `seed` already in the dataset."""
        return {int(e["shot"]) for e in self.writer.episodes if e.get("session_seed") == seed
                and e.get("shot") is not None}

    def __call__(self, s: ShotResult) -> None:
        frames, meas, meta = episode_tables(s)
        meta.update(self.extra_meta)
        rec = s.run.world.spike
        self.writer.add_episode(frames, f"return the ball to region {s.run.target}", meta, meas,
                                None if rec is None else rec.spikes, _spike_side(s))
        self.writer.write_meta_if_stale()  # nothing else keeps this shot: listed now

    def append_staged(self, folder: Path, shot: ShotResult | None = None) -> int:
        """Append the episode a worker staged in `folder` (stage_episode); its spike file is linked into the
        dataset (the staged one stays until the run completes). Returns the episode's index."""
        import json as _json

        from spikepingpong.data.dataset import DatasetError
        from spikepingpong.data.images import ImageColumn

        try:
            head = _json.loads((folder / "episode.json").read_text())
            with np.load(folder / "episode.npz") as z:
                frames = {k[7:]: z[k] for k in z.files if k.startswith("frames/")}
                meas = {k[5:]: z[k] for k in z.files if k.startswith("meas/")}
                arrays = {k: z[k] for k in z.files if k.startswith("images/")}
            for key in sorted({k[7:].rsplit("/", 1)[0] for k in arrays}):
                frames[key] = ImageColumn.from_arrays(arrays, f"images/{key}")
        except (OSError, ValueError, KeyError) as exc:
            raise DatasetError(f"{folder}: a staged episode that does not open ({exc})") from None
        spikes_file = side = None
        if head["spikes"]:
            spikes_file = folder / "spikes.dat"
            side = _json.loads((folder / "spikes.json").read_text())
        return self.writer.add_episode(frames, head["task"], head["meta"], meas, spike_meta=side,
                                       spikes_file=spikes_file)


def make_recorder(root: Path | str, scenario: str, seed: int, predictor: str = "system1",
                  system2: str = "none", policy: str = "fixed", camera: str = "rendered",
                  image_size: tuple[int, int] | None = None) -> DatasetRecorder:
    """The recorder of a session into the dataset at `root` (DatasetRecorder)."""
    return DatasetRecorder(root, scenario, seed, predictor, system2, policy, camera, image_size)
