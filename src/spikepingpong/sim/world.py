"""The simulated world: one shot at a time, on one clock, in one fixed step order.

The world knows the truth and records it; what it hands out is only what sensors measured (camera
frames through `SimCamera.read`, landing reports, spike recordings) and, through the `Arm`
interface, the arm's joint state. Each 1 ms step (`World.step`) does, in this order:

1. the paddle's pose at t from the arm's joints (forward kinematics) and its velocity (the derivative of
   the kinematics along qd: the Jacobian times qd);
2. the ball from t to t + dt against that paddle (events, the racket contact included, are located
   inside the step; the paddle moves with its velocity during the step);
3. the arm's servo from t to t + dt (the commands it was sent before the step; `SimulatedArm`);
4. t += dt; then the sensors: every RGB-D frame whose exposure has closed is rendered (ball blurred
   over its exposure, the paddle and the arm's links drawn where they are) and queued for delivery at
   its arrival time; the spike camera records the window its trigger chose (below).

The spike camera is triggered as a real one would be, from measurements, never from the truth. With
the default "measured" trigger (`SpikeCameraConfig`) the host keeps the camera's stream in a ring
buffer and the loop saves the window around the contact the RGB-D track shows
(`save_spike_window`, from `perception.contact_time`), its region of interest on the measured point,
once the window is over. With "predicted", once the shot has its stroke the loop passes the
controller's newest hittable prediction (the predictor's hit point and time, and the planned face
normal) with `trigger_spike`; when the predicted window opens it is frozen, and once it has closed
the camera renders it, its region of interest centred on the predicted point. (With "measured" the
prediction only bounds how long the turn is awaited.) A contact the window or the region missed is
counted, not hidden. Of the fixed spike cameras (a ring round the default stroke's face normal) the one
whose view meets the planned face closest to the angle the measurement likes is used.

The runtime (runtime/loop.py) calls the controller between steps: frames that have arrived, then
on every 4 ms EGM tick one arm cycle. While the ball is out of the arm's reach (approaching and more
than `reach_margin_s` away from the hitting region, or flying away after the hit, or past the arm)
it is flown ahead in blocks, which gives the same path as 1 ms steps (the arm cannot touch it) in a
fraction of the time; within reach it is stepped 1 ms at a time against the moving paddle. The ball
does not collide with the arm's links, only with the paddle's blade.
"""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.arm import SimulatedArm
from spikepingpong.control.kinematics import QD_MAX, RobotMount, fk_frames, fk_paddle, link_segments
from spikepingpong.control.strike import DEFAULT_STROKE_DEG, stroke_orientation
from spikepingpong.geometry import look_at, rot
from spikepingpong.interfaces import Frame
from spikepingpong.packing import CompactPickle
from spikepingpong.physics import DT, BallState, EventKind, Events, PaddleState, PhysicsParams, Status, simulate
from spikepingpong.physics.events import DECISIVE
from spikepingpong.sim.camera import Capsule, Disc, RgbdCamera
from spikepingpong.sim.landing import LandingCamera, LandingReport
from spikepingpong.spike import contacts as SPK
from spikepingpong.spike.sensor import SensorConfig as SpikeSensorConfig

LINK_RADIUS = 0.055  # m, the IRB 120's links drawn as capsules of about its casting's half-width
LINK_RGB = (225.0, 225.0, 218.0)  # the IRB 120's white
PEDESTAL_RADIUS = 0.10  # m, the column the arm stands on, from the floor to its base
PEDESTAL_RGB = (70.0, 70.0, 75.0)

# within the arm's reach the ball is flown ahead without the paddle only while it stays farther from the paddle's
# centre than the blade's radius, the ball's and this margin, counting the paddle moving at its bound's speed
CONTACT_MARGIN = 0.01  # m
CLEAR_SPEED_MARGIN = 2.0  # m/s on the ball's speed in the block's a-priori length (gravity, spin, a bounce)
CLEAR_BLOCK_MAX = 20  # most 1 ms steps flown ahead at once within the arm's reach (the bound assumes its pose)

_FLYING = int(Status.FLYING)  # (an IntEnum compared with a numpy integer is slow, and asked every step)


SPIKE_TRIGGERS = ("measured", "predicted")


# The spike window's readouts by trigger. The measurement's frames start 8 ticks in (their TFP half-window), 3 ticks
# apart (`MeasureConfig`), and the break of the ball's track needs 9 ticks clear of it and two frames beyond on either
# side: a contact is measurable from (ticks / 2 - 20) ticks before the window's centre to about as far after it, where
# the last frames fall (with frames 2 ticks apart, as the figures below were measured: 8 ms, 3.05 ms before and 2.95
# after). "measured": 8 ms (from 3.0 ms before the centre to 2.85 ms after): on 237 contacts (camera model 191,
# rendered 46; System 1, fixed stroke) the measured turn was a median 0.3 ms from the contact, p95 0.9-1.1 ms, 2
# beyond 2 ms, at most 2.5 ms (a 7 ms window would measure from 2.5 ms before to 2.45 after); on 146 of them (camera
# model) every window the 10 ms one measured was measured as closely in 8 ms (MAE lateral / vertical 0.23 / 0.31 mm
# against 0.23 / 0.32) and in 7 ms (0.22 / 0.32; 46 rendered: 0.20 / 0.26 against 0.21 / 0.22). The measurement's cost
# goes with the window's length. "predicted": 10 ms (4.0 ms before, 3.95 after), for the predictor's error (the
# physics predictor's p90 ~2 ms; System 1's 5-15 ms loses contacts either way).
WINDOW_TICKS = {"measured": 8 * SPK.TICKS // 5, "predicted": 2 * SPK.TICKS}


def own_half_bounce(events: Events, after_t: float) -> float | None:
    """When the ball, after `after_t` (the return's contact), first met the table, the net, the floor or the
    world's bounds, if that was a bounce on the table's robot half (y <= 0): the first such event decides
    the shot (`eval.metrics.classify`: "own_half"). None otherwise, or if there is none yet."""
    i = events.first_after(after_t + 1e-9, DECISIVE)
    if i is None or events.kind[i] != EventKind.TABLE or not events.p[i, 1] <= 0:
        return None
    return float(events.t[i])


@dataclass(frozen=True)
class SpikeCameraConfig:
    """The spike cameras (Spike M1K40-like, 20 kHz): fixed, 2 m from the hitting region, on a ring
    `off_normal_deg` off the default stroke's face normal at `azimuths_deg` around it (all at least
    1.3 m above the table). The contact measurement needs the camera 20-35 deg off the face's normal
    (square-on, a bounce runs along the line of sight: spike/contacts.py), and the random strokes of
    IMPACT's data turn the face by up to ~27 deg: one camera at 28 deg saw 41 % of their faces at an
    angle it can measure, these four 99 % (by the planned normal; the camera nearest `best_deg` is
    used). Only a region of interest `roi` px square around the contact is simulated, for
    `window_ticks` readouts centred on its time.

    `trigger` says where that window comes from. "measured" (the default): the host keeps the camera's
    stream in a ring buffer and saves the window around the contact the RGB-D track measured once it
    has shown the turn (`perception.contact_time`, through `save_spike_window`), about 1 ms off the
    true contact. "predicted": the window is armed from the controller's last prediction before it
    opens (`trigger_spike`); System 1's time is 5-15 ms off, which loses half its contacts and keeps
    the ones it predicted well (a biased set of labels). With "measured", a contact whose turn the
    track has not shown by `turn_wait_s` after the predicted time goes without a recording."""

    enabled: bool = True
    trigger: str = "measured"  # "measured" or "predicted" (above)
    turn_wait_s: float = 0.25  # s after the predicted contact to wait for the measured turn (ring buffer)
    preset: str = "noisy"
    distance_m: float = SPK.CAMERA_DISTANCE
    off_normal_deg: float = 25.0
    azimuths_deg: tuple[float, ...] = (-60.0, -15.0, 15.0, 60.0)
    best_deg: float = 27.5  # the middle of the measurement's 20-35 deg
    focal_px: float = SPK.FOCAL_PX
    side_px: int = SPK.SENSOR_SIDE
    roi: int = SPK.ROI
    # readouts in the window (None: by the trigger, `WINDOW_TICKS`)
    ticks: int | None = None
    sample_every: int = SPK.SAMPLE_EVERY

    def __post_init__(self) -> None:
        if self.trigger not in SPIKE_TRIGGERS:
            raise ValueError(f"trigger: expected one of {SPIKE_TRIGGERS}, got {self.trigger!r}")
        if not self.turn_wait_s > 0 or self.window_ticks < 1:
            raise ValueError(f"turn_wait_s > 0 s and ticks >= 1 are required, got {self.turn_wait_s}, "
                             f"{self.window_ticks}")

    @property
    def window_ticks(self) -> int:
        """The window's readouts: `ticks`, or the trigger's (`WINDOW_TICKS`)."""
        return WINDOW_TICKS[self.trigger] if self.ticks is None else int(self.ticks)

    @property
    def half_window_s(self) -> float:
        return 0.5 * self.window_ticks / SpikeSensorConfig().rate_hz


@dataclass(frozen=True)
class WorldConfig:
    dt: float = DT
    launch_delay_s: float = 0.10  # s from the episode's start to the launch: the camera is running
    max_episode_s: float = 3.0  # s after the launch
    reach_margin_s: float = 0.015  # s: stepping 1 ms at a time starts this long before the ball can reach
    reach_y: float = -1.05  # m: nearer the robot than this, the paddle may meet the ball
    block_steps: int = 100  # most 1 ms steps flown ahead at once where the arm cannot reach the ball
    # (in real time keep it small: a block is computed in one go, and a long one makes the loop late)
    spike: SpikeCameraConfig = field(default_factory=SpikeCameraConfig)
    mount: RobotMount = field(default_factory=RobotMount)


@dataclass
class ContactTruth:
    """The racket contact as the physics resolved it."""

    t: float
    p_ball: np.ndarray  # ball centre at contact (3,) m
    v_in: np.ndarray
    v_out: np.ndarray
    offset_mm: np.ndarray  # (2,) in paddle coordinates: x right, y up, looking at the face
    paddle_centre: np.ndarray  # (3,) m at contact
    paddle_rotation: np.ndarray  # (3, 3) R_world_paddle
    paddle_velocity: np.ndarray  # (3,) m/s


@dataclass
class SpikeRecording:
    spikes: np.ndarray  # (T, H, W) bool
    t0: float  # s of the first readout (the window's centre, the contact as triggered, less half the window)
    rate_hz: float
    f_px: float
    principal: tuple[float, float]  # of the region of interest
    roi_origin: tuple[int, int]  # (u0, v0) on the full sensor
    T_world_cam: np.ndarray
    camera: int = 0  # which of the fixed spike cameras
    contact_in_window: bool = True  # the true contact fell inside the window and the region (truth, for reports)


@dataclass(frozen=True)
class SpikeTrigger:
    """What the controller's prediction told the spike camera: the contact time (s), the ball's centre
    there (3,) m and the face normal the plan meets it with (3,)."""

    t: float
    p: np.ndarray
    normal: np.ndarray


class SimCamera:
    """The RGB-D camera as the controller sees it (it implements interfaces.Camera): frames queued by
    the world, handed over once they have arrived."""

    def __init__(self, camera: RgbdCamera):
        self.camera = camera
        self.K = camera.config.K
        self._queue: deque[Frame] = deque()

    def push(self, frame: Frame) -> None:
        self._queue.append(frame)

    def read(self, now: float) -> list[Frame]:
        out = []
        while self._queue and self._queue[0].t_arrival <= now + 1e-9:
            f = self._queue.popleft()
            out.append(f.result() if hasattr(f, "result") else f)  # a frame rendered in another process
        return out


def interpolate_path(times, positions, t: float) -> np.ndarray | None:
    """A sampled path's position at time t (s): linear between samples times (T,) of positions (T, 3);
    None before the first sample or after the last."""
    if len(times) == 0 or t < times[0] - 1e-12 or t > times[-1] + 1e-12:
        return None
    i = min(bisect.bisect_left(times, t), len(times) - 1)  # t may pass the end by rounding
    if i == 0:
        return np.asarray(positions[0])
    t0, t1 = times[i - 1], times[i]
    a = (t - t0) / (t1 - t0)
    return (1 - a) * np.asarray(positions[i - 1]) + a * np.asarray(positions[i])


JointSource = Callable[[], tuple[np.ndarray, np.ndarray]]  # -> (q, qd) of the real (simulated) arm


class World(CompactPickle):
    """One shot's world. `arm` is the simulated arm stepped by the world (backend `sim`); with another
    arm (the fake EGM controller) pass `joints`, which reads its true joint state, and step the world
    on the wall clock."""

    def __init__(self, shot: BallState, params: PhysicsParams, camera: RgbdCamera, landing: LandingCamera,
                 config: WorldConfig | None = None, arm: SimulatedArm | None = None,
                 joints: JointSource | None = None, t0: float = 0.0, spike_seed: int = 0):
        if (arm is None) == (joints is None):
            raise ValueError("World: give either the simulated arm or a joint source, not both or neither")
        self.config = cfg = config or WorldConfig()
        self.params = params
        self.arm = arm
        self._joints = joints if joints is not None else self._sim_joints
        self.camera = SimCamera(camera)
        self.landing_camera = landing
        self.t = float(t0)
        self.t_launch = self.t + cfg.launch_delay_s
        self._ball: BallState | None = None  # the ball's state at self._ball_t, once launched
        self._shot = shot
        self._ball_t = self.t_launch
        self.times: list[float] = []  # the truth, every 1 ms from the launch
        self.positions: list[np.ndarray] = []
        self.velocities: list[np.ndarray] = []
        self._events: list[Events] = []
        self._new_events = False
        self._paddle: tuple[float, PaddleState] | None = None
        self._vp = 0.0  # m/s: the paddle's speed bound when the last block within reach was sized
        self.contact: ContactTruth | None = None
        self.landing: LandingReport | None = None
        self.spike: SpikeRecording | None = None
        self.spike_missed: str | None = None  # why a contact has no recording (the window passed without it)
        self._spike_request: SpikeTrigger | None = None  # the latest prediction, until the window opens
        self._spike_window: SpikeTrigger | None = None  # frozen when it opens; with "measured", the saved one
        self._spike_done = False
        self._spike_seed = spike_seed
        self._next_exposure = np.ceil(self.t * camera.config.rate_hz) / camera.config.rate_hz
        self.t_end: float | None = None  # when the episode's outcome was settled
        self._fault_t: float | None = None  # when the return first bounced on the robot's own half, if it did

    # -- the arm -------------------------------------------------------------------------------------
    def true_joints(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) of the real arm now: the simulated servo, or the fake EGM controller's (the truth:
        what the controller reads may be older or noisier)."""
        return self._joints()

    def _sim_joints(self) -> tuple[np.ndarray, np.ndarray]:
        assert self.arm is not None
        s = self.arm.read_state()
        return s.q, s.qd

    def paddle(self) -> PaddleState:
        """The paddle now: pose from the joints, velocity and angular velocity from the derivative of the
        kinematics (computed once per step: the joints change only when the arm moves on)."""
        if self._paddle is not None and self._paddle[0] == self.t:
            return self._paddle[1]
        q, qd = self._joints()
        m = self.config.mount
        T = fk_paddle(q, m)
        # velocity and angular velocity as the directional derivative of the forward kinematics along qd
        # (the same as the Jacobian times qd, to O(eps), at a third of its cost)
        eps = 1e-5
        T1 = fk_paddle(q + eps * qd, m)
        v = (T1[:3, 3] - T[:3, 3]) / eps
        dR = (T1[:3, :3] - T[:3, :3]) / eps @ T[:3, :3].T  # the skew matrix of omega
        omega = 0.5 * np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
        pad = PaddleState(T[:3, 3][None], T[:3, :3][None], v[None], omega[None])
        self._paddle = (self.t, pad)
        return pad

    def arm_objects(self, q: np.ndarray) -> list[Disc | Capsule]:
        m = self.config.mount
        T = fk_paddle(q, m)
        objs: list[Disc | Capsule] = [Disc(T[:3, 3], T[:3, 2], C.PADDLE_RADIUS)]
        segments = link_segments(q, m)
        base = segments[0][0]
        objs.append(Capsule(np.array([base[0], base[1], C.FLOOR_Z]), base, PEDESTAL_RADIUS, PEDESTAL_RGB))
        objs += [Capsule(a, b, LINK_RADIUS, LINK_RGB) for a, b in segments]
        return objs

    # -- the ball ------------------------------------------------------------------------------------
    def ball_at(self, t: float) -> np.ndarray | None:
        """The true ball centre at time t (linear between the 1 ms samples); None before the launch or
        after the recorded path."""
        return interpolate_path(self.times, self.positions, t)

    @property
    def flying(self) -> bool:
        return self._ball is None or int(self._ball.status[0]) == _FLYING

    @property
    def done(self) -> bool:
        return self.t_end is not None and self.t >= self.t_end

    def _record(self, r) -> None:
        for t, p, v in zip(r.times[1:], r.positions[1:, 0], r.velocities[1:, 0], strict=True):
            self.times.append(float(t))
            self.positions.append(p.copy())
            self.velocities.append(v.copy())

    def _block_steps(self) -> tuple[int, bool]:
        """How many 1 ms steps the ball may be flown ahead without the paddle (0: step with it), and whether
        the flight must then be checked against where the paddle can be (`_clear_of_paddle`)."""
        b = self._ball
        assert b is not None
        p, v = b.p[0], b.v[0]
        cfg = self.config
        if self.contact is not None:
            centre = self.paddle().centre[0]
            if v[1] > 0 and np.linalg.norm(p - centre) > 0.25:
                return cfg.block_steps, False  # the return flight: it cannot come back to the paddle
            return self._clear_steps(), True
        if v[1] < 0 and p[1] < C.HITTING_PLANE_Y - 0.35:
            return cfg.block_steps, False  # past the arm: it flies on to the floor
        if v[1] < 0 and p[1] > cfg.reach_y:
            time_to_reach = (p[1] - cfg.reach_y) / -v[1]  # drag only slows it: a safe bound
            n = min(cfg.block_steps, int(max(0.0, time_to_reach - cfg.reach_margin_s) / cfg.dt))
            if n >= 2:
                return n, False
            return self._clear_steps(), True
        if v[1] >= 0 and p[1] > cfg.reach_y:
            return cfg.block_steps, False  # moving away without having been hit (it never came)
        return self._clear_steps(), True

    def _paddle_speed_bound(self) -> float:
        """m/s the paddle's centre cannot exceed while the arm keeps about this pose: each joint turns at
        most its QD_MAX (the servo holds it there) about an axis through its frame's origin, one of the two
        link ends next to it (the larger distance is taken, so the bound holds whichever it is), with half
        as much again for the pose's change over a block."""
        q, _ = self._joints()
        T_wb = self.config.mount.T_world_base
        origins = np.array([T_wb[:3, 3]] + [(T_wb @ T)[:3, 3] for T in fk_frames(q)[:6]])  # base, joints 1-6
        d = np.linalg.norm(origins - self.paddle().centre[0], axis=1)
        return 1.5 * float(QD_MAX @ np.maximum(d[:-1], d[1:]))

    @property
    def _contact_reach(self) -> float:
        """m from the paddle's centre within which the ball's centre may meet the blade (with a margin)."""
        return self.params.paddle_radius + self.params.ball_radius + CONTACT_MARGIN

    def _clear_steps(self) -> int:
        """Within the arm's reach: how many 1 ms steps the ball cannot meet the paddle in, whatever the arm
        does (0 or 1: step with it). The ball's own path is checked after the flight (`_clear_of_paddle`).
        Only with the simulated arm, whose joints move on the world's clock: another joint source (the fake
        EGM controller's) runs on the wall clock, which a late tick lets move the paddle further."""
        b = self._ball
        assert b is not None
        cfg = self.config
        if self.arm is None:
            return 0
        gap = float(np.linalg.norm(b.p[0] - self.paddle().centre[0])) - self._contact_reach
        if gap <= 0:
            return 0
        self._vp = vp = self._paddle_speed_bound()
        closing = float(np.linalg.norm(b.v[0])) + vp + CLEAR_SPEED_MARGIN
        # (n + 1 steps of closing: the check after the flight allows each sample a step's movement more)
        n = min(cfg.block_steps, CLEAR_BLOCK_MAX, int(gap / (closing * cfg.dt)) - 1)
        return n if n >= 2 else 0

    def _clear_of_paddle(self, r) -> bool:
        """Whether a flight of the ball without the paddle (from now) stays where no paddle moving at the
        bound's speed can meet it, sample by sample (each a step's movement later, to hold between them)."""
        centre = self.paddle().centre[0]
        dt = self.config.dt
        k = np.arange(1, r.positions.shape[0])
        d = np.linalg.norm(r.positions[1:, 0] - centre, axis=1)
        step = np.linalg.norm(r.velocities[1:, 0], axis=1) * dt
        return bool(np.all(d - self._vp * (k + 1) * dt - step > self._contact_reach))

    def _advance_ball(self, t_target: float) -> None:
        """Fly the ball until its path is known up to t_target (s)."""
        cfg = self.config
        if self._ball is None:
            if t_target < self.t_launch - 1e-12:
                return
            self._ball = self._shot_state()
            self._ball_t = self.t_launch
            self.times.append(self.t_launch)
            self.positions.append(self._shot.p[0].copy())
            self.velocities.append(self._shot.v[0].copy())
        while self._ball_t < t_target - 1e-12 and self.flying:
            n, check = self._block_steps()
            if n >= 2:
                r = simulate(self._ball, self.params, n * cfg.dt, cfg.dt, record_every=1)
                if not check or self._clear_of_paddle(r):
                    self._take(r)
                    continue
            r = simulate(self._ball, self.params, cfg.dt, cfg.dt, record_every=1, paddle=self.paddle())
            self._take(r)

    def _take(self, r) -> None:
        self._record(r)
        if r.events.t.size:
            self._events.append(r.events)
            self._new_events = True
        self._ball = r.final
        self._ball_t = float(r.final.t)
        racket = r.events.of(EventKind.RACKET)
        if self.contact is None and racket.t.size:
            pad = self.paddle()
            self.contact = ContactTruth(float(racket.t[0]), racket.p[0].copy(), racket.v_in[0].copy(),
                                        racket.v_out[0].copy(), racket.offset_mm[0].copy(),
                                        pad.centre[0] + pad.velocity[0] * (float(racket.t[0]) - self.t),
                                        pad.rotation[0].copy(), pad.velocity[0].copy())

    @property
    def events(self) -> Events:
        return Events.concat(self._events) if self._events else Events.concat([])

    # -- the clock -----------------------------------------------------------------------------------
    def step(self) -> None:
        """One 1 ms step in the documented order (module docstring)."""
        cfg = self.config
        t1 = self.t + cfg.dt
        self._advance_ball(t1)
        if self.arm is not None:
            self.arm.advance(cfg.dt)
        self.t = t1
        self._sensors()
        self._settle()

    def _sensors(self) -> None:
        cam = self.camera.camera
        half = 0.5 * cam.config.exposure_s
        while self._next_exposure + half <= self.t + 1e-12:
            q, _ = self._joints()
            frame = cam.capture(self._next_exposure, self.ball_at, objects=self.arm_objects(q))
            if frame is not None:
                self.camera.push(frame)
            self._next_exposure += 1.0 / cam.config.rate_hz
        sp = self.config.spike
        if not sp.enabled or self._spike_done:
            return
        if sp.trigger == "measured":
            req = self._spike_request
            if self.contact is not None and req is not None and self.t >= req.t + sp.turn_wait_s:
                self._spike_done = True
                self.spike_missed = "the RGB-D track showed no turn in time: no window was saved"
            return
        if self._spike_window is None and self._spike_request is not None \
                and self.t >= self._spike_request.t - sp.half_window_s:
            self._spike_window = self._spike_request  # the camera is armed: later predictions come too late
        w = self._spike_window
        if w is not None and self.t >= w.t + sp.half_window_s + 1e-3:
            self._spike_done = True
            if self.contact is not None:
                self.spike = self._record_spikes(w)
            else:
                self.spike_missed = "the window closed before any contact"

    def save_spike_window(self, t: float, p: np.ndarray, normal: np.ndarray) -> bool:
        """With the "measured" trigger: save the spike camera's window centred on time t (s), its region
        of interest on p (3,) m, the camera chosen for the face normal (3,): the contact the RGB-D
        track measured. The window must be over (in the ring buffer; one still to come is refused with a
        ValueError). The first window that holds the contact is the episode's recording: True. A window
        without it (a kink in the track that was no stroke) records nothing and leaves the camera
        waiting: False, as for a request that cannot be used (non-finite, or none is due)."""
        sp = self.config.spike
        if not sp.enabled or sp.trigger != "measured" or self._spike_done:
            return False
        if not (np.isfinite(t) and np.all(np.isfinite(p)) and np.all(np.isfinite(normal))):
            return False
        if t + sp.half_window_s > self.t + 1e-9:
            raise ValueError(f"save_spike_window: the window around t = {t:.4f} s is not over at {self.t:.4f} s")
        if self.contact is None or abs(self.contact.t - t) > sp.half_window_s:
            # (the simulator's shortcut for what the rig would find measuring this window: no contact in it)
            self.spike_missed = "no contact in the window around the measured turn (not a stroke)"
            return False
        w = SpikeTrigger(float(t), np.array(p, float), np.array(normal, float))
        self._spike_window, self._spike_done = w, True
        self.spike_missed = None
        self.spike = self._record_spikes(w)
        return True

    def trigger_spike(self, t: float, p: np.ndarray, normal: np.ndarray) -> None:
        """The controller's prediction of the contact (time s, ball centre (3,) m, face normal (3,)):
        the spike camera's trigger. Updates until the predicted window opens; then it is fixed."""
        if self._spike_window is None and np.isfinite(t) and np.all(np.isfinite(p)):
            self._spike_request = SpikeTrigger(float(t), np.array(p, float), np.array(normal, float))

    def _settle(self) -> None:
        """Decide when the episode's outcome is known: the return's first landing has been reported, or
        its first bounce was on the robot's own half (a fault, whatever the ball does next: `eval.metrics.
        classify` takes the first bounce), or the ball stopped, or time ran out. The spike window, if one is
        pending, is waited for in every case."""
        if self.t_end is not None:
            return
        cfg = self.config
        if self.contact is not None and self.landing is None and self._new_events:
            self._new_events = False
            events = self.events
            self.landing = self.landing_camera.observe(events, after_t=self.contact.t)
            if self.landing is None:
                self._fault_t = own_half_bounce(events, self.contact.t)
        timeout = self.t >= self.t_launch + cfg.max_episode_s
        if self.landing is not None:
            self.t_end = max(self.landing.t_arrival, self._spike_due())
        elif self._fault_t is not None:
            self.t_end = max(self.t, self._fault_t, self._spike_due())
        elif not self.flying or timeout:
            self.t_end = max(self.t, self._spike_due())
        elif self.contact is not None and self._ball_t > self.contact.t + 1.5:
            self.t_end = max(self.t, self._spike_due())

    def _spike_due(self) -> float:
        """When the triggered spike window has closed and been recorded (now, if none is pending)."""
        sp = self.config.spike
        w = self._spike_window or self._spike_request
        if not sp.enabled or self._spike_done or w is None or self.contact is None:
            return self.t
        if sp.trigger == "measured":  # the turn's measurement is awaited until then
            return w.t + sp.turn_wait_s
        return w.t + sp.half_window_s + 1e-3

    # -- the spike camera ------------------------------------------------------------------------------
    def spike_camera_poses(self) -> list[np.ndarray]:
        """T_world_cam of each fixed spike camera, aimed at the hitting region's centre."""
        sp = self.config.spike
        n = stroke_orientation(DEFAULT_STROKE_DEG, self.config.mount)[:, 2]
        a = np.cross(n, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        aim = np.array([0.0, C.HITTING_PLANE_Y, 0.20])
        poses = []
        for az in sp.azimuths_deg:
            view = rot(rot(n, np.radians(az)) @ a, np.radians(sp.off_normal_deg)) @ n
            poses.append(look_at(aim + sp.distance_m * view, aim))
        return poses

    def _spike_camera_for(self, normal: np.ndarray) -> int:
        """The camera whose line of sight meets a face of this normal nearest the best angle."""
        best = []
        for T in self.spike_camera_poses():
            to_cam = T[:3, 3] - np.array([0.0, C.HITTING_PLANE_Y, 0.20])
            cos = float(normal @ to_cam / (np.linalg.norm(normal) * np.linalg.norm(to_cam)))
            best.append(abs(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) - self.config.spike.best_deg))
        return int(np.argmin(best))

    def _record_spikes(self, w: SpikeTrigger) -> SpikeRecording:
        from spikepingpong.spike.contacts import record
        from spikepingpong.spike.scene import Contact, PinholeCamera, roi_camera
        from spikepingpong.spike.sensor import preset

        sp, c = self.config.spike, self.contact
        assert c is not None
        k = self._spike_camera_for(w.normal)
        full = PinholeCamera(sp.focal_px, sp.side_px / 2, sp.side_px / 2, sp.side_px, sp.side_px,
                             self.spike_camera_poses()[k])
        cam, origin = roi_camera(full, w.p, sp.roi)  # on the trigger's point, never the truth
        contact = Contact(c.paddle_centre, c.paddle_rotation, c.paddle_velocity, c.t, c.p_ball, c.v_in, c.v_out,
                          c.offset_mm)
        sensor = preset(sp.preset, bayer=True)
        t0 = w.t - sp.half_window_s
        spikes = record(contact, cam, sensor, self._spike_seed, ticks=sp.window_ticks, sample_every=sp.sample_every,
                        t0=t0)
        u, v = cam.project(c.p_ball)
        inside = (abs(c.t - w.t) <= sp.half_window_s and 0 <= u < cam.width and 0 <= v < cam.height)
        return SpikeRecording(spikes, t0, sensor.rate_hz, cam.f, (cam.cx, cam.cy), origin, cam.T_world_cam, k,
                              bool(inside))

    # -- the truth -----------------------------------------------------------------------------------
    def truth_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times (T,), positions (T, 3), velocities (T, 3)) of the ball's true path so far."""
        if not self.times:
            z = np.zeros((0, 3))
            return np.zeros(0), z, z
        return np.array(self.times), np.array(self.positions), np.array(self.velocities)

    def crossing(self) -> tuple[float, np.ndarray] | None:
        """When and where the incoming ball crosses the hitting plane in this episode's physics with no
        paddle in the way (the point System 1 aims for); None if it never reaches the plane."""
        r = simulate(self._shot_state(), self.params, self.config.max_episode_s, self.config.dt,
                     stop_y=C.HITTING_PLANE_Y, stop_dir=-1.0)
        has, t, p = r.events.first(EventKind.PLANE, 1)
        return (float(t[0]), p[0].copy()) if has[0] else None

    def _shot_state(self) -> BallState:
        return BallState(self._shot.p.copy(), self._shot.v.copy(), self._shot.w.copy(), self.t_launch)
