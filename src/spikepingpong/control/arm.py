"""One `Arm` interface and the simulated arm; the safety gate every command passes is safety.py.

Backends (lerobot-style, STYLE 3): `SimulatedArm` (the EGM servo model on the world's clock) and
`EgmArm` (egm.py, the real robot over UDP). `send_command` submits a command to the arm's gate and
returns what the gate lets through; on no backend does any other path reach the servo or the wire.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from spikepingpong._jit import njit
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX
from spikepingpong.control.safety import EGM_PERIOD, SafetyConfig, SafetyCounters, SafetyLayer

__all__ = ["EGM_PERIOD", "Arm", "ArmFault", "ArmState", "JointCommand", "SafetyConfig", "SafetyCounters",
           "SafetyLayer", "ServoConfig", "ServoModel", "SimulatedArm"]


class ArmFault(RuntimeError):
    """The arm can no longer be commanded (its link died, or it refused to go on): it holds."""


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
    def _submit(self, cmd: JointCommand) -> JointCommand:
        """Hand `cmd` to the gate; the sample the gate sends for it."""

    @abstractmethod
    def now(self) -> float:
        """The arm's clock (s): simulated time or the wall clock."""

    def send_command(self, cmd: JointCommand) -> JointCommand:
        """Submit `cmd` to the safety gate; returns the command the gate lets through (safety.py)."""
        if not self.is_connected:
            raise RuntimeError(f"{type(self).__name__}: send_command before connect()")
        return self._submit(cmd)


@dataclass(frozen=True)
class ServoConfig:
    """The EGM position servo: qd = LP(gain (q_ref - q) + qd_ref), with a transport delay (DESIGN §8)."""

    gain: float = 12.0  # 1/s (EGM's PosCorrGain-like proportional gain; 5-20 in DESIGN §8)
    lowpass_hz: float = 40.0  # Hz, first-order filter on the velocity demand (20-100 Hz)
    delay: float = 0.012  # s of transport delay before a reference takes effect (10-20 ms)

    def __post_init__(self) -> None:
        if not (self.gain > 0 and self.lowpass_hz > 0 and self.delay >= 0):
            raise ValueError(f"ServoConfig: expected gain > 0, lowpass_hz > 0, delay >= 0, got {self}")


@njit(cache=True)
def _servo_step(q: np.ndarray, qd: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray, gain: float, alpha: float,
                h: float, qd_max: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> None:
    """One step of h s of the servo, in place (q, qd): the velocity demand gain (q_ref - q) + qd_ref within
    the speed limits, low-passed (alpha), integrated, and stopped at a joint limit."""
    for j in range(q.shape[0]):
        demand = min(max(gain * (q_ref[j] - q[j]) + qd_ref[j], -qd_max[j]), qd_max[j])
        qd[j] += alpha * (demand - qd[j])
        q[j] = min(max(q[j] + h * qd[j], q_min[j]), q_max[j])
        if q[j] <= q_min[j] or q[j] >= q_max[j]:
            qd[j] = 0.0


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
        q_ref, qd_ref = np.array(q_ref, float), np.array(qd_ref, float)  # copies: the step reads them later
        if q_ref.shape != (6,) or qd_ref.shape != (6,):  # the compiled step reads six values unchecked
            raise ValueError(f"servo reference: expected 6 joint positions and 6 speeds, got shapes {q_ref.shape} "
                             f"and {qd_ref.shape}")
        self._queue.append((t + self.config.delay, q_ref, qd_ref))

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
            _servo_step(self.q, self.qd, q_ref, qd_ref, float(self.config.gain), alpha, h, QD_MAX, Q_MIN, Q_MAX)


class SimulatedArm(Arm):
    """The arm in the simulated world: the servo model, advanced by the world's clock. Its "wire" is the
    servo's reference input; `wire_tap`, if given, receives every (t, q, qd) the gate sends there."""

    def __init__(self, q0: np.ndarray | None = None, servo: ServoConfig | None = None,
                 safety: SafetyLayer | None = None, t0: float = 0.0,
                 wire_tap: list[tuple[float, np.ndarray, np.ndarray]] | None = None):
        super().__init__(safety)
        from spikepingpong.control.strike import READY_Q

        self._q0 = np.array(READY_Q if q0 is None else q0, float)
        self._servo_cfg = servo or ServoConfig()
        self._servo: ServoModel | None = None
        self._t = float(t0)
        self._tap = wire_tap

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

    def _submit(self, cmd: JointCommand) -> JointCommand:
        self.safety.submit(cmd.q, cmd.qd, self._t)
        if self._due():
            return self._send()
        q, qd = self.safety.preview()
        return JointCommand(q, qd)

    def _due(self) -> bool:
        """Is a new sample due? The servo takes one every EGM period, on the arm's own clock, whoever
        submitted what in between (as the EGM endpoint answers each robot packet)."""
        return self._t - self.safety.last_emit >= self.safety.config.period - 1e-9

    def _send(self) -> JointCommand:
        assert self._servo is not None
        q, qd = self.safety.emit(self._t)
        self._servo.command(self._t, q, qd)
        if self._tap is not None:
            self._tap.append((self._t, q, qd))
        return JointCommand(q, qd)

    def advance(self, dt: float) -> None:
        """Move the world's clock on by dt (s), sending the gate's sample whenever one is due (if the
        commands stopped, the gate brakes the arm to rest)."""
        if self._servo is None:
            raise RuntimeError("SimulatedArm: advance before connect()")
        if self._due():
            self._send()
        self._servo.advance(self._t, dt)
        self._t += dt
