"""One `Arm` interface, the single safety layer every command passes through, and the simulated arm.

Backends (lerobot-style, STYLE 3): `SimulatedArm` (the EGM servo model on the world's clock) and
`EgmArm` (egm.py, the real robot over UDP). `send_command` returns the command actually sent, after
the safety layer: joint limits, a per-cycle step bounded by the speed limits, NaN/inf rejected, the
paddle never below the table surface, and a watchdog that holds position when commands stop.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX, RobotMount, fk_paddle

EGM_PERIOD = 0.004  # s: EGM runs at 250 Hz (ABB Application manual EGM, 3HAC073318-001)


@dataclass(frozen=True)
class ArmState:
    """Measured joints at time t (s): q (6,) rad, qd (6,) rad/s."""

    t: float
    q: np.ndarray
    qd: np.ndarray


@dataclass(frozen=True)
class JointCommand:
    """A joint reference: q (6,) rad and an optional speed reference qd (6,) rad/s."""

    q: np.ndarray
    qd: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", np.array(self.q, dtype=float).reshape(-1))
        object.__setattr__(self, "qd", np.array(self.qd, dtype=float).reshape(-1))
        if self.q.shape != (6,) or self.qd.shape != (6,):
            raise ValueError(f"JointCommand: expected 6 joints, got q {self.q.shape}, qd {self.qd.shape}")


@dataclass(frozen=True)
class SafetyConfig:
    """What the safety layer allows. Times in s, distances in m."""

    period: float = EGM_PERIOD  # s between commands: the step bound is QD_MAX * period
    watchdog_timeout: float = 0.020  # s without a command before the arm holds (5 EGM cycles)
    table_clearance: float = 0.01  # m the paddle's lowest point keeps above the table surface
    mount: RobotMount = field(default_factory=RobotMount)


@dataclass
class SafetyCounters:
    rejected_nonfinite: int = 0
    clamped_limits: int = 0
    clamped_step: int = 0
    blocked_table: int = 0
    watchdog_holds: int = 0


class SafetyLayer:
    """The one place every arm command passes through (DESIGN §8). Stateful: it remembers the last
    command it let through, which bounds the next one's step."""

    def __init__(self, config: SafetyConfig | None = None):
        self.config = config or SafetyConfig()
        self.counters = SafetyCounters()
        self._last: JointCommand | None = None
        self._last_time: float | None = None

    def reset(self, q_measured: np.ndarray) -> None:
        """Start from the measured position (on connect, or after a robot restart)."""
        q = np.asarray(q_measured, float)
        self._last = JointCommand(np.clip(q, Q_MIN, Q_MAX), np.zeros(6))
        self._last_time = None

    def paddle_clear_of_table(self, q: np.ndarray) -> bool:
        """True unless the paddle's disc reaches below the table surface while over the table."""
        T = fk_paddle(q, self.config.mount)
        c, n = T[:3, 3], T[:3, 2]
        # the lowest point of a disc of radius R with normal n lies R * sqrt(1 - n_z^2) below its centre
        low = c[2] - C.PADDLE_RADIUS * math.sqrt(max(0.0, 1.0 - n[2] * n[2]))
        reach = C.PADDLE_RADIUS
        over = abs(c[0]) <= C.HALF_WIDTH + reach and abs(c[1]) <= C.HALF_LENGTH + reach
        return not over or low >= self.config.table_clearance

    def filter(self, cmd: JointCommand, now: float) -> JointCommand:
        """The command that may be sent at time `now` (s) in place of `cmd`."""
        if self._last is None:
            raise RuntimeError("SafetyLayer.filter before reset(q_measured): the arm is not connected")
        cfg, last = self.config, self._last
        if not (np.all(np.isfinite(cmd.q)) and np.all(np.isfinite(cmd.qd))):
            self.counters.rejected_nonfinite += 1
            return self._hold(now)
        q = np.clip(cmd.q, Q_MIN, Q_MAX)
        if np.any(q != cmd.q):
            self.counters.clamped_limits += 1
        max_step = QD_MAX * cfg.period
        step = np.clip(q - last.q, -max_step, max_step)
        if np.any(step != q - last.q):
            self.counters.clamped_step += 1
        q = last.q + step
        qd = np.clip(cmd.qd, -QD_MAX, QD_MAX)
        if not self.paddle_clear_of_table(q):
            self.counters.blocked_table += 1
            return self._hold(now)
        return self._accept(JointCommand(q, qd), now)

    def watchdog(self, now: float) -> JointCommand | None:
        """The hold command if no command came for watchdog_timeout, else None."""
        if self._last is None or self._last_time is None:
            return None
        if now - self._last_time > self.config.watchdog_timeout:
            self.counters.watchdog_holds += 1
            return JointCommand(self._last.q, np.zeros(6))
        return None

    def _hold(self, now: float) -> JointCommand:
        assert self._last is not None
        return self._accept(JointCommand(self._last.q, np.zeros(6)), now)

    def _accept(self, cmd: JointCommand, now: float) -> JointCommand:
        self._last, self._last_time = cmd, now
        return cmd


class Arm(ABC):
    """An arm that takes joint commands. Features can be read before connecting."""

    joint_names = ("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")
    q_min, q_max, qd_max = Q_MIN, Q_MAX, QD_MAX

    def __init__(self, safety: SafetyLayer | None = None):
        self.safety = safety or SafetyLayer()

    @property
    @abstractmethod
    def is_connected(self) -> bool: ...

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def disconnect(self) -> None: ...

    @abstractmethod
    def read_state(self) -> ArmState: ...

    @abstractmethod
    def _write(self, cmd: JointCommand) -> None: ...

    @abstractmethod
    def now(self) -> float:
        """The arm's clock (s): simulated time or the wall clock."""

    def send_command(self, cmd: JointCommand) -> JointCommand:
        """Send `cmd` through the safety layer; returns the command actually sent."""
        if not self.is_connected:
            raise RuntimeError(f"{type(self).__name__}: send_command before connect()")
        safe = self.safety.filter(cmd, self.now())
        self._write(safe)
        return safe


@dataclass(frozen=True)
class ServoConfig:
    """The EGM position servo: qd = LP(gain (q_ref - q) + qd_ref), with a transport delay (DESIGN §8)."""

    gain: float = 12.0  # 1/s (EGM's PosCorrGain-like proportional gain; 5-20 in DESIGN §8)
    lowpass_hz: float = 40.0  # Hz, first-order filter on the velocity demand (20-100 Hz)
    delay: float = 0.012  # s of transport delay before a reference takes effect (10-20 ms)

    def __post_init__(self) -> None:
        if not (self.gain > 0 and self.lowpass_hz > 0 and self.delay >= 0):
            raise ValueError(f"ServoConfig: expected gain > 0, lowpass_hz > 0, delay >= 0, got {self}")


class ServoModel:
    """The robot's joint servo, integrated at 1 ms: pure state plus `step`."""

    def __init__(self, q0: np.ndarray, config: ServoConfig | None = None):
        self.config = config or ServoConfig()
        self.q = np.array(q0, dtype=float)
        self.qd = np.zeros(6)
        self._queue: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._ref = (self.q.copy(), np.zeros(6))

    def command(self, t: float, q_ref: np.ndarray, qd_ref: np.ndarray) -> None:
        """A reference received at time t; it acts from t + delay."""
        self._queue.append((t + self.config.delay, np.asarray(q_ref, float), np.asarray(qd_ref, float)))

    def hold(self) -> None:
        """Stop where it is (motors off / a restart): drop every pending reference."""
        self._queue.clear()
        self._ref = (self.q.copy(), np.zeros(6))

    def advance(self, t: float, dt: float) -> None:
        """Integrate from t to t + dt (dt a multiple of 1 ms is exact to the model)."""
        n = max(1, int(round(dt / 1e-3)))
        h = dt / n
        alpha = 1.0 - math.exp(-2 * math.pi * self.config.lowpass_hz * h)
        for k in range(n):
            now = t + k * h
            while self._queue and self._queue[0][0] <= now + 1e-12:
                _, q_ref, qd_ref = self._queue.popleft()
                self._ref = (q_ref, qd_ref)
            q_ref, qd_ref = self._ref
            demand = np.clip(self.config.gain * (q_ref - self.q) + qd_ref, -QD_MAX, QD_MAX)
            self.qd += alpha * (demand - self.qd)
            self.q = np.clip(self.q + h * self.qd, Q_MIN, Q_MAX)
            self.qd = np.where((self.q <= Q_MIN) | (self.q >= Q_MAX), 0.0, self.qd)


class SimulatedArm(Arm):
    """The arm in the simulated world: the servo model, advanced by the world's clock."""

    def __init__(self, q0: np.ndarray | None = None, servo: ServoConfig | None = None,
                 safety: SafetyLayer | None = None, t0: float = 0.0):
        super().__init__(safety)
        from spikepingpong.control.strike import READY_Q

        self._q0 = np.array(READY_Q if q0 is None else q0, float)
        self._servo_cfg = servo or ServoConfig()
        self._servo: ServoModel | None = None
        self._t = float(t0)

    @property
    def is_connected(self) -> bool:
        return self._servo is not None

    def connect(self) -> None:
        self._servo = ServoModel(self._q0, self._servo_cfg)
        self.safety.reset(self._q0)

    def disconnect(self) -> None:
        self._servo = None

    def now(self) -> float:
        return self._t

    def read_state(self) -> ArmState:
        if self._servo is None:
            raise RuntimeError("SimulatedArm: read_state before connect()")
        return ArmState(self._t, self._servo.q.copy(), self._servo.qd.copy())

    def _write(self, cmd: JointCommand) -> None:
        assert self._servo is not None
        self._servo.command(self._t, cmd.q, cmd.qd)

    def advance(self, dt: float) -> None:
        """Move the world's clock on by dt (s); the watchdog holds the arm if commands stopped."""
        if self._servo is None:
            raise RuntimeError("SimulatedArm: advance before connect()")
        hold = self.safety.watchdog(self._t)
        if hold is not None:
            self._servo.command(self._t, hold.q, hold.qd)
        self._servo.advance(self._t, dt)
        self._t += dt
