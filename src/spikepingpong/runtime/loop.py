"""The runtime: a multi-rate loop over a clock that runs one shot (an episode) at a time.

At every 1 ms tick, in this order: the frames that have arrived go to the controller (prediction
on each frame); on every 4 ms EGM tick the arm's state is read, the controller computes a command
and the arm gets it through its safety layer; then the world steps 1 ms (sim/world.py).

Backends:
- `sim`: all in process on simulated time, as fast as the machine allows. The arm is the servo model
  (`SimulatedArm`), fresh at the ready pose for every shot; nothing waits, so no deadline can be
  missed, but each frame's and each cycle's compute is timed and counted against its real deadline
  (the frame period, the 4 ms EGM period) as an overrun.
- `sim-egm`: real time. The controller drives the fake IRB 120 controller (control/egm.py) over UDP on
  127.0.0.1 through `EgmArm`, a hardware-in-the-loop rehearsal; the world steps on the wall clock and
  reads the fake robot's true joints for the paddle. Ticks that start late are overruns, as are EGM
  cycles the endpoint answered late.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field

import numpy as np

from spikepingpong.control.arm import EGM_PERIOD, Arm, JointCommand, SimulatedArm
from spikepingpong.control.strike import READY_Q
from spikepingpong.data.images import FrameImages
from spikepingpong.interfaces import Camera
from spikepingpong.packing import CompactPickle
from spikepingpong.perception.contact_time import ContactTime, ContactTimer
from spikepingpong.physics import BallState, PhysicsParams
from spikepingpong.runtime.controller import Controller, FrameRecord, SkipReason, StrokeContext
from spikepingpong.sim.camera import RgbdCamera
from spikepingpong.sim.landing import LandingCamera
from spikepingpong.sim.world import World, WorldConfig

BACKENDS = ("sim", "sim-egm")
CYCLE_TICKS = int(round(EGM_PERIOD / 1e-3))  # 1 ms ticks per EGM cycle
START_LEAD_S = 0.002  # s, sim-egm: the world's clock starts this far ahead of the rig's (its construction: 0.1 ms)


@dataclass
class CycleLog(CompactPickle):
    """Every EGM cycle of an episode: time, measured joints, the command sent (after safety) and the
    controller's compute time."""

    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    qd: list[np.ndarray] = field(default_factory=list)
    cmd_q: list[np.ndarray] = field(default_factory=list)
    cmd_qd: list[np.ndarray] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)
    q_true: list[np.ndarray] = field(default_factory=list)  # the arm's true joints (the truth; in sim = q)

    def add(self, t: float, q: np.ndarray, qd: np.ndarray, sent: JointCommand, compute_s: float,
            q_true: np.ndarray) -> None:
        self.t.append(t)
        self.q_true.append(np.asarray(q_true, float).copy())
        self.q.append(np.asarray(q, float).copy())
        self.qd.append(np.asarray(qd, float).copy())
        self.cmd_q.append(sent.q.copy())
        self.cmd_qd.append(sent.qd.copy())
        self.compute_s.append(compute_s)


@dataclass
class Timing:
    frame_s: list[float] = field(default_factory=list)
    cycle_s: list[float] = field(default_factory=list)
    frame_overruns: int = 0  # frames whose processing took longer than the frame period
    cycle_overruns: int = 0  # EGM cycles whose compute (or, in real time, whose start) missed 4 ms
    late_ticks: int = 0  # real time only: 1 ms ticks that started more than one EGM period late
    wall_s: float = 0.0
    sim_s: float = 0.0


@dataclass
class EpisodeRun:
    """One shot as run: the world (the truth), the controller's records and the arm's cycles."""

    world: World
    frames: list[FrameRecord]
    cycles: CycleLog
    timing: Timing
    target: str
    stroke: np.ndarray | None
    aim: np.ndarray | None
    aim_time: float | None
    swing_planned: bool  # a swing was planned (the shot was not skipped)
    skip_reason: SkipReason | None
    crossing: tuple[float, np.ndarray] | None
    safety: dict
    decision: StrokeContext | None = None  # what the stroke policy saw when it chose the stroke
    decision_frame: int | None = None  # the index in `frames` of the frame it decided on
    swing_speed: float | None = None  # m/s at contact, when the policy chose it (None: the configured one)
    revisions: int = 0  # times a revising policy (the planner) changed the stroke after its first
    images: FrameImages | None = None  # each of `frames`' colour images (JPEG, downscaled), when recorded


class SpikeSaver:
    """The spike camera's measured trigger (`SpikeCameraConfig.trigger` "measured"): the contact the
    RGB-D track shows (`perception.contact_time`), from the measurements the controller made of the
    frames, and the window around it saved once it is over. The controller's compute is not charged
    for it: it is the data-collection rig's, and the controller never sees its answer."""

    def __init__(self) -> None:
        self.timer = ContactTimer()
        self._pending: ContactTime | None = None

    def after_frame(self, world: World, controller: Controller, rec: FrameRecord) -> None:
        found = self.timer.add(rec.t_exposure, rec.p_meas)
        if found is not None:
            self._pending = found
        self.poll(world, controller)

    def poll(self, world: World, controller: Controller) -> None:
        c = self._pending
        if c is not None and world.t >= c.t + world.config.spike.half_window_s:
            self._pending = None
            # as with the predicted trigger, only a shot with a planned stroke's face; a kink that was no
            # stroke (the world records nothing) sends the timer on to look for a later one
            if controller.stroke is not None and not world.save_spike_window(c.t, c.p, controller.face_normal):
                self.timer.reject()


def _spike_saver(world: World) -> SpikeSaver | None:
    sp = world.config.spike
    return SpikeSaver() if sp.enabled and sp.trigger == "measured" else None


def _tick(world: World, controller: Controller, arm: Arm, k: int, log: CycleLog, timing: Timing,
          frame_period: float, images: FrameImages | None = None, saver: SpikeSaver | None = None) -> None:
    now = world.t
    camera: Camera = world.camera  # the controller's only view of the scene: frames that have arrived
    for frame in camera.read(now):
        if images is not None:
            images.add(frame.bgr)
        rec = controller.on_frame(frame, now)
        timing.frame_s.append(rec.compute_s)
        timing.frame_overruns += rec.compute_s > frame_period
        # the spike camera's trigger: the newest hittable prediction, once the shot has its stroke, at the time
        # the plan meets the ball (the predictor's, moved by System 2's hit-time correction); with the
        # measured trigger, it only bounds how long the measured turn is awaited
        if controller.stroke is not None and rec.prediction is not None and rec.prediction.hittable:
            world.trigger_spike(rec.prediction.time + controller.time_correction_s, rec.prediction.point,
                                controller.face_normal)
        if saver is not None:
            saver.after_frame(world, controller, rec)
    if saver is not None:
        saver.poll(world, controller)
    if k % CYCLE_TICKS == 0:
        state = arm.read_state()
        t0 = time.perf_counter()
        cmd = controller.on_cycle(state, now)
        dt = time.perf_counter() - t0
        sent = arm.send_command(cmd)
        log.add(now, state.q, state.qd, sent, dt, world.true_joints()[0])
        timing.cycle_s.append(dt)
        timing.cycle_overruns += dt > EGM_PERIOD


def _safety_counts(arm: Arm) -> dict[str, int]:
    """The arm's gate counters and, over EGM, the endpoint's faults (foreign peers, refused restarts...)."""
    out = arm.safety.counters.as_dict()
    faults = getattr(arm, "faults", None)
    if faults is not None:
        out.update(faults())
    return out


def _finish(world: World, controller: Controller, arm: Arm, log: CycleLog, timing: Timing,
            before: dict[str, int] | None = None, images: FrameImages | None = None) -> EpisodeRun:
    """The episode as run; `before`: the arm's counts when it began (an arm that outlives the episode,
    as the EGM rig's does, reports this episode's own events only)."""
    safety = _safety_counts(arm)
    if before is not None:
        safety = {k: v - before.get(k, 0) for k, v in safety.items()}
    return EpisodeRun(world, controller.frames, log, timing, controller.target, controller.stroke, controller.aim,
                      controller.aim_time, controller.plan is not None, controller.skip_reason, world.crossing(),
                      safety, controller.decision, controller.decision_frame, controller.swing_speed,
                      controller.revisions, images)


def run_episode_sim(shot: BallState, params: PhysicsParams, controller: Controller, target: str,
                    camera: RgbdCamera, landing: LandingCamera, config: WorldConfig | None = None,
                    spike_seed: int = 0, rng: np.random.Generator | int | None = None,
                    image_size: tuple[int, int] | None = None) -> EpisodeRun:
    """One shot on simulated time (backend `sim`); `rng` seeds the controller's draws for this shot;
    `image_size` (width, height): keep every frame's colour image, downscaled (EpisodeRun.images)."""
    started = time.perf_counter()
    arm = SimulatedArm(READY_Q)
    arm.connect()
    world = World(shot, params, camera, landing, config, arm=arm, spike_seed=spike_seed)
    controller.reset(READY_Q, target, rng)
    log, timing = CycleLog(), Timing()
    images = None if image_size is None else FrameImages(image_size)
    period = 1.0 / camera.config.rate_hz
    k = 0
    saver = _spike_saver(world)
    while not world.done:
        _tick(world, controller, arm, k, log, timing, period, images, saver)
        world.step()
        k += 1
    timing.wall_s = time.perf_counter() - started
    timing.sim_s = world.t
    return _finish(world, controller, arm, log, timing, images=images)


class EgmRig:
    """The `sim-egm` rig: the fake controller on 127.0.0.1 (its own thread, real time) and `EgmArm`
    talking to it. `close()` stops both; the fake robot's thread ends by itself after `max_s`."""

    def __init__(self, max_s: float = 600.0, port: int = 0):
        import socket
        import threading

        from spikepingpong.control.egm import EgmArm, FakeRobot

        if port == 0:  # a free port on the loopback
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
        self.robot = FakeRobot(port=port)
        self.thread = threading.Thread(target=self.robot.run, args=(max_s,), name="fake-robot", daemon=True)
        self.thread.start()
        self.arm = EgmArm(port=port)
        self.arm.connect()
        self.t0 = self.robot.t0

    def now(self) -> float:
        """The fake robot's clock: its EGM tm (ms) counts from the same origin."""
        return time.monotonic() - self.t0

    def joints(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.robot.servo
        return s.q.copy(), s.qd.copy()

    def close(self) -> None:
        self.arm.disconnect()
        self.robot.stop()
        self.thread.join(timeout=2.0)


def run_episode_egm(rig: EgmRig, shot: BallState, params: PhysicsParams, controller: Controller, target: str,
                    camera: RgbdCamera, landing: LandingCamera, config: WorldConfig | None = None,
                    spike_seed: int = 0, settle_s: float = 1.0,
                    rng: np.random.Generator | int | None = None,
                    image_size: tuple[int, int] | None = None) -> EpisodeRun:
    """One shot in real time against the fake EGM controller (backend `sim-egm`). The arm first goes
    back to the ready pose (the previous shot's retreat) for up to `settle_s`."""
    arm = rig.arm
    before = _safety_counts(arm)
    controller.reset(READY_Q, target, rng)
    end = time.monotonic() + settle_s
    while time.monotonic() < end:  # hold the ready pose, stream it, until the arm is there
        q, _ = rig.joints()
        arm.send_command(JointCommand(READY_Q))
        if np.max(np.abs(q - READY_Q)) < np.radians(0.2):
            break
        time.sleep(EGM_PERIOD)
    # the world's clock starts a little ahead of the rig's, so that its construction does not make the
    # first ticks late; the loop's wall time runs from its first tick's due time (the settling above and
    # the construction are not simulated time)
    t_start = rig.now() + START_LEAD_S
    world = World(shot, params, camera, landing, config, joints=rig.joints, t0=t_start, spike_seed=spike_seed)
    log, timing = CycleLog(), Timing()
    images = None if image_size is None else FrameImages(image_size)
    period = 1.0 / camera.config.rate_hz
    k = 0
    saver = _spike_saver(world)
    # no cyclic garbage collection inside the real-time loop: its pauses grow with everything the process
    # holds (earlier shots' results) and made ticks late; it runs once the episode is over
    gc_enabled = gc.isenabled()
    gc.freeze()
    gc.disable()
    try:
        while not world.done:
            wait = world.t - rig.now()
            if wait > 0:
                time.sleep(wait)
            elif -wait > EGM_PERIOD:
                timing.late_ticks += 1
            late = rig.now() - world.t
            _tick(world, controller, arm, k, log, timing, period, images, saver)
            if k % CYCLE_TICKS == 0 and late > EGM_PERIOD:
                timing.cycle_overruns += 1
            world.step()
            k += 1
    except BaseException:
        if hasattr(camera, "drain"):  # best effort: the episode's own error is the one to report
            try:
                camera.drain()
            except Exception:
                pass
        raise
    finally:
        gc.unfreeze()
        if gc_enabled:
            gc.enable()
    # from the first tick's due time to the end of the last, or to the world's clock if that is ahead (the
    # last tick moved it 1 ms on): exactly the simulated time for a loop that kept pace, more for one that
    # ended behind the wall clock
    timing.wall_s = max(rig.now(), world.t) - t_start
    timing.sim_s = world.t - t_start
    if hasattr(camera, "drain"):  # frames still being rendered elsewhere when the episode ended
        camera.drain()
    return _finish(world, controller, arm, log, timing, before, images)
