"""ABB Externally Guided Motion over UDP: the PC-side endpoint, the `EgmArm`, and a fake controller.

The robot controller sends an ``EgmRobot`` every 4 ms; the PC answers each with an ``EgmSensor``
(header seqno + 1, tm in ms, mtype CORRECTION; ``planned.joints`` in degrees and optionally
``speedRef.joints`` in deg/s). The endpoint drains every queued datagram and keeps the newest,
counts and drops anything malformed, detects a robot restart (its seqno back to 0), and honours the
motor, MCI and RAPID state flags: unless motors are on, MCI running and RAPID running, it answers
with the measured position (no motion) and restarts the safety layer there.

`FakeRobot` plays the controller on 127.0.0.1 for tests and rehearsals: the servo model of arm.py,
a 4 ms cycle, and configurable delay, loss and reordering. Every loop here is bounded in time.
"""

from __future__ import annotations

import math
import random
import socket
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from spikepingpong.control import egm_messages as pb
from spikepingpong.control.arm import EGM_PERIOD, Arm, ArmState, JointCommand, SafetyLayer, ServoConfig, ServoModel

DEFAULT_PORT = 6510  # the port ABB's EGM examples configure for the sensor (UC device)
MAX_DATAGRAM = 1400  # bytes: an EgmRobot is ~200 bytes; anything larger than one frame is refused


# Kernel receive time stamps (Linux SO_TIMESTAMPNS, struct timespec in CLOCK_REALTIME): the reply
# latency is measured from when the datagram reached the socket, not from when Python woke up.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)


def _kernel_time(ancdata) -> float | None:
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack("qq", data[:16])
            return sec + nsec * 1e-9
    return None


class EgmProtocolError(ValueError):
    """A datagram that is not a usable EGM message."""


def encode_sensor(seqno: int, tm_ms: int, q_deg: np.ndarray, qd_deg: np.ndarray | None = None) -> bytes:
    """An EgmSensor datagram. Refuses non-finite joints: a NaN never reaches the wire."""
    q_deg = np.asarray(q_deg, float)
    if q_deg.shape != (6,) or not np.all(np.isfinite(q_deg)):
        raise EgmProtocolError(f"refusing to encode joints {q_deg}: expected 6 finite values")
    msg = pb.EgmSensor()
    msg.header.seqno = int(seqno) & 0xFFFFFFFF
    msg.header.tm = int(tm_ms) & 0xFFFFFFFF
    msg.header.mtype = pb.MSGTYPE_CORRECTION
    msg.planned.joints.joints.extend(float(v) for v in q_deg)
    if qd_deg is not None:
        qd_deg = np.asarray(qd_deg, float)
        if qd_deg.shape != (6,) or not np.all(np.isfinite(qd_deg)):
            raise EgmProtocolError(f"refusing to encode speeds {qd_deg}: expected 6 finite values")
        msg.speedRef.joints.joints.extend(float(v) for v in qd_deg)
    return msg.SerializeToString()


def encode_robot(seqno: int, tm_ms: int, q_deg: np.ndarray, planned_deg: np.ndarray | None = None,
                 motors_on: bool = True, mci_running: bool = True, rapid_running: bool = True,
                 converged: bool = False) -> bytes:
    """An EgmRobot datagram, as the controller sends it (the fake controller uses this)."""
    msg = pb.EgmRobot()
    msg.header.seqno = int(seqno) & 0xFFFFFFFF
    msg.header.tm = int(tm_ms) & 0xFFFFFFFF
    msg.header.mtype = pb.MSGTYPE_DATA
    msg.feedBack.joints.joints.extend(float(v) for v in q_deg)
    msg.planned.joints.joints.extend(float(v) for v in (q_deg if planned_deg is None else planned_deg))
    msg.motorState.state = pb.MOTORS_ON if motors_on else pb.MOTORS_OFF
    msg.mciState.state = pb.MCI_RUNNING if mci_running else pb.MCI_STOPPED
    msg.rapidExecState.state = pb.RAPID_RUNNING if rapid_running else pb.RAPID_STOPPED
    msg.mciConvergenceMet = converged
    return msg.SerializeToString()


@dataclass(frozen=True)
class RobotPacket:
    """What one EgmRobot says: seqno, tm (ms), feedback joints q_deg (6,), and the state flags."""

    seqno: int
    tm_ms: int
    q_deg: np.ndarray
    motors_on: bool
    mci_running: bool
    rapid_running: bool

    @property
    def may_move(self) -> bool:
        return self.motors_on and self.mci_running and self.rapid_running


def decode_robot(data: bytes) -> RobotPacket:
    """Parse and check an EgmRobot datagram; raises EgmProtocolError for anything unusable."""
    if len(data) > MAX_DATAGRAM:
        raise EgmProtocolError(f"oversized datagram ({len(data)} bytes)")
    msg = pb.EgmRobot()
    try:
        msg.ParseFromString(data)
    except Exception as exc:  # protobuf raises DecodeError and, on some inputs, RuntimeWarning-like errors
        raise EgmProtocolError(f"not an EgmRobot ({exc})") from None
    if not msg.HasField("header") or not msg.header.HasField("seqno"):
        raise EgmProtocolError("EgmRobot without a header seqno")
    q = np.array(msg.feedBack.joints.joints, float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise EgmProtocolError(f"EgmRobot feedback joints: expected 6 finite values, got {q.size}")
    return RobotPacket(
        seqno=int(msg.header.seqno), tm_ms=int(msg.header.tm), q_deg=q,
        motors_on=msg.motorState.state == pb.MOTORS_ON if msg.HasField("motorState") else False,
        mci_running=msg.mciState.state == pb.MCI_RUNNING if msg.HasField("mciState") else False,
        rapid_running=msg.rapidExecState.state == pb.RAPID_RUNNING if msg.HasField("rapidExecState") else False,
    )


def decode_sensor(data: bytes) -> tuple[int, np.ndarray, np.ndarray | None]:
    """(seqno, planned joints deg (6,), speed ref deg/s (6,) or None) of an EgmSensor datagram."""
    if len(data) > MAX_DATAGRAM:
        raise EgmProtocolError(f"oversized datagram ({len(data)} bytes)")
    msg = pb.EgmSensor()
    try:
        msg.ParseFromString(data)
    except Exception as exc:
        raise EgmProtocolError(f"not an EgmSensor ({exc})") from None
    q = np.array(msg.planned.joints.joints, float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise EgmProtocolError(f"EgmSensor planned joints: expected 6 finite values, got {q.size}")
    qd = np.array(msg.speedRef.joints.joints, float) if msg.HasField("speedRef") else None
    if qd is not None and (qd.shape != (6,) or not np.all(np.isfinite(qd))):
        qd = None
    return int(msg.header.seqno), q, qd


@dataclass
class EndpointStats:
    received: int = 0
    answered: int = 0
    malformed: int = 0
    stale: int = 0  # older than the newest already seen (reordered), dropped
    superseded: int = 0  # drained behind a newer one in the same poll
    restarts: int = 0
    held_by_state: int = 0
    latencies_s: list[float] = field(default_factory=list)


class EgmEndpoint:
    """The PC's side of EGM: a UDP socket on `port` that answers every EgmRobot.

    Thread-safe: `set_command` may be called from the control loop while `serve` runs in its own
    thread. `host` defaults to 127.0.0.1; give "0.0.0.0" to face a real controller.
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", safety: SafetyLayer | None = None,
                 send_speed: bool = True):
        self.safety = safety or SafetyLayer()
        self.stats = EndpointStats()
        self.send_speed = send_speed
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.settimeout(0.05)
        self._stamped = False
        if _SO_TIMESTAMPNS is not None:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamped = True
            except OSError:
                pass
        self.port = self._sock.getsockname()[1]
        self._lock = threading.Lock()
        self._wanted: JointCommand | None = None
        self._wanted_time = -math.inf
        self._sent: JointCommand | None = None
        self._latest: RobotPacket | None = None
        self._qd_estimate = np.zeros(6)
        self._last_seqno: int | None = None
        self._seq_out = 0
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.first_packet = threading.Event()

    # --- the control loop's side ---------------------------------------------------------------
    def set_command(self, cmd: JointCommand) -> JointCommand:
        """The command to stream from now on, after the safety layer; returns what will be sent.

        The filter runs under the endpoint's lock: the network thread resets the same safety layer
        on a restart or when the robot may not move."""
        with self._lock:
            if self._latest is None:
                raise RuntimeError("EgmEndpoint: no robot packet yet; the robot's position is unknown")
            safe = self.safety.filter(cmd, time.monotonic())
            self._wanted, self._wanted_time = safe, time.monotonic()
            return safe

    def stream(self, safe: JointCommand) -> None:
        """Stream a command that has already passed this endpoint's safety layer."""
        with self._lock:
            self._wanted, self._wanted_time = safe, time.monotonic()

    def latest(self) -> RobotPacket | None:
        with self._lock:
            return self._latest

    def velocity_estimate(self) -> np.ndarray:
        """Joint speeds (6,) rad/s from the last two robot packets (EGM feedback carries none)."""
        with self._lock:
            return self._qd_estimate.copy()

    # --- the network side ----------------------------------------------------------------------
    def _recv(self) -> tuple[bytes, tuple, float]:
        """(data, address, arrival time on the wall clock) of one datagram."""
        data, anc, _, addr = self._sock.recvmsg(65536, 64)
        stamp = _kernel_time(anc) if self._stamped else None
        return data, addr, time.time() if stamp is None else stamp

    def _drain(self) -> list[tuple[bytes, tuple, float]]:
        """Every datagram queued now: the first blocking (with the socket timeout), the rest not."""
        out = []
        try:
            out.append(self._recv())
        except (TimeoutError, BlockingIOError):
            return out
        except OSError:
            if self._stop.is_set():
                return out
            raise
        self._sock.setblocking(False)
        try:
            while len(out) < 1000:
                out.append(self._recv())
        except BlockingIOError:
            pass
        finally:
            self._sock.settimeout(0.05)
        return out

    def poll_once(self) -> bool:
        """Receive what is queued, keep the newest robot packet, answer it. True if it answered."""
        batch = self._drain()
        newest: tuple[RobotPacket, tuple, float] | None = None
        for data, addr, t_arrival in batch:
            self.stats.received += 1
            try:
                pkt = decode_robot(data)
            except EgmProtocolError:
                self.stats.malformed += 1
                continue
            if newest is not None:
                self.stats.superseded += 1
                if pkt.seqno < newest[0].seqno and pkt.seqno != 0:
                    continue
            newest = (pkt, addr, t_arrival)
        if newest is None:
            return False
        pkt, addr, t_arrival = newest
        with self._lock:
            restart = self._last_seqno is not None and pkt.seqno == 0 and self._last_seqno != 0
            if self._last_seqno is not None and not restart and pkt.seqno <= self._last_seqno:
                self.stats.stale += 1
                return False
            q_meas = np.radians(pkt.q_deg)
            if self._latest is None or restart:
                if restart:
                    self.stats.restarts += 1
                    self._wanted = None
                self.safety.reset(q_meas)
            if self._latest is not None and not restart and pkt.tm_ms > self._latest.tm_ms:
                dt = (pkt.tm_ms - self._latest.tm_ms) / 1000.0
                self._qd_estimate = np.radians(pkt.q_deg - self._latest.q_deg) / dt
            self._latest, self._last_seqno = pkt, pkt.seqno
            if not pkt.may_move:
                self.stats.held_by_state += 1
                self.safety.reset(q_meas)
                cmd = JointCommand(q_meas, np.zeros(6))
                self._wanted = None
            else:
                hold = self.safety.watchdog(time.monotonic())
                if hold is not None:  # the control loop fell silent: hold the last command
                    cmd = hold
                elif self._wanted is not None:
                    cmd = self._wanted
                else:  # nothing asked yet: stay where the robot is
                    cmd = JointCommand(q_meas if self._sent is None else self._sent.q, np.zeros(6))
            self._sent = cmd
            self._seq_out += 1
            data = encode_sensor(self._seq_out, int((time.monotonic() - self._t0) * 1000), np.degrees(cmd.q),
                                 np.degrees(cmd.qd) if self.send_speed else None)
        self._sock.sendto(data, addr)
        self.stats.answered += 1
        self.stats.latencies_s.append(time.time() - t_arrival)
        if not self.first_packet.is_set():
            self.first_packet.set()
        return True

    def serve(self, duration: float | None = None) -> None:
        """Answer robot packets until stop() (or for `duration` s)."""
        end = math.inf if duration is None else time.monotonic() + duration
        while not self._stop.is_set() and time.monotonic() < end:
            self.poll_once()

    def start(self) -> None:
        self._thread = threading.Thread(target=self.serve, name="egm-endpoint", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._sock.close()


class EgmArm(Arm):
    """The real robot (or the fake controller) over EGM: commands are streamed by a background thread
    that answers every robot packet; `send_command` sets the command to stream after the safety layer."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", connect_timeout: float = 5.0,
                 safety: SafetyLayer | None = None):
        super().__init__(safety)
        self._port, self._host, self._timeout = port, host, connect_timeout
        self.endpoint: EgmEndpoint | None = None

    @property
    def is_connected(self) -> bool:
        return self.endpoint is not None

    def connect(self) -> None:
        ep = EgmEndpoint(self._port, self._host, self.safety)
        ep.start()
        if not ep.first_packet.wait(self._timeout):
            ep.stop()
            raise TimeoutError(f"no EGM packet from the robot on {self._host}:{self._port} "
                               f"within {self._timeout:.1f} s (is EGMRunJoint running on the controller?)")
        self.endpoint = ep

    def disconnect(self) -> None:
        if self.endpoint is not None:
            self.endpoint.stop()
            self.endpoint = None

    def now(self) -> float:
        return time.monotonic()

    def read_state(self) -> ArmState:
        if self.endpoint is None or (pkt := self.endpoint.latest()) is None:
            raise RuntimeError("EgmArm: read_state before connect()")
        return ArmState(pkt.tm_ms / 1000.0, np.radians(pkt.q_deg), self.endpoint.velocity_estimate())

    def send_command(self, cmd: JointCommand) -> JointCommand:
        """As Arm.send_command, with the safety filter run under the endpoint's lock (see set_command)."""
        if self.endpoint is None:
            raise RuntimeError("EgmArm: send_command before connect()")
        return self.endpoint.set_command(cmd)

    def _write(self, cmd: JointCommand) -> None:
        assert self.endpoint is not None
        self.endpoint.stream(cmd)


@dataclass(frozen=True)
class NetworkImpairment:
    """What the fake network does to each datagram: delay (s), loss and reorder probabilities."""

    delay: float = 0.0
    loss: float = 0.0
    reorder: float = 0.0

    def __post_init__(self) -> None:
        if not (self.delay >= 0 and 0 <= self.loss < 1 and 0 <= self.reorder < 1):
            raise ValueError(f"NetworkImpairment: expected delay >= 0 and probabilities in [0, 1), got {self}")


class _DelayLine:
    def __init__(self, imp: NetworkImpairment, rng: random.Random):
        self.imp, self.rng = imp, rng
        self.q: deque[tuple[float, bytes]] = deque()

    def push(self, now: float, data: bytes) -> None:
        if self.rng.random() < self.imp.loss:
            return
        self.q.append((now + self.imp.delay, data))
        if len(self.q) >= 2 and self.rng.random() < self.imp.reorder:
            a, b = self.q.pop(), self.q.pop()
            self.q.append((b[0], a[1]))
            self.q.append((a[0], b[1]))

    def due(self, now: float) -> list[bytes]:
        out = []
        while self.q and self.q[0][0] <= now:
            out.append(self.q.popleft()[1])
        return out


@dataclass
class FakeRobotStats:
    sent: int = 0
    replies: int = 0
    bad_replies: int = 0


class FakeRobot:
    """The robot controller's side of EGM on 127.0.0.1: a 4 ms cycle, the servo model, and an impaired
    network. `run(duration)` is bounded; `restart()` sets its seqno back to 0 as a rebooted controller."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", q0_deg: np.ndarray | None = None,
                 servo: ServoConfig | None = None, network: NetworkImpairment | None = None, seed: int = 0,
                 period: float = EGM_PERIOD):
        from spikepingpong.control.strike import READY_Q

        self.target = (host, port)
        self.period = period
        q0 = np.radians(q0_deg) if q0_deg is not None else READY_Q
        self.servo = ServoModel(q0, servo)
        rng = random.Random(seed)
        net = network or NetworkImpairment()
        self._out, self._in = _DelayLine(net, rng), _DelayLine(net, rng)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self.stats = FakeRobotStats()
        self.seqno = 0
        self.motors_on = self.mci_running = self.rapid_running = True
        self._stop = threading.Event()
        self._t0 = time.monotonic()

    @property
    def t0(self) -> float:
        """The `time.monotonic()` reading its clock (the EgmRobot tm, in ms) counts from."""
        return self._t0

    def restart(self) -> None:
        self.seqno = 0

    def stop(self) -> None:
        self._stop.set()

    def _receive(self, now: float) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except BlockingIOError:
                break
            self._in.push(now, data)
        for data in self._in.due(now):
            try:
                _, q_deg, qd_deg = decode_sensor(data)
            except EgmProtocolError:
                self.stats.bad_replies += 1
                continue
            self.stats.replies += 1
            if self.motors_on and self.mci_running and self.rapid_running:
                self.servo.command(now - self._t0, np.radians(q_deg),
                                   np.zeros(6) if qd_deg is None else np.radians(qd_deg))

    def cycle(self) -> None:
        """One 4 ms controller cycle: take replies, move the servo, send the next EgmRobot."""
        now = time.monotonic()
        t = now - self._t0
        self._receive(now)
        self.servo.advance(t, self.period)
        data = encode_robot(self.seqno, int(t * 1000), np.degrees(self.servo.q), motors_on=self.motors_on,
                            mci_running=self.mci_running, rapid_running=self.rapid_running)
        self._out.push(now, data)
        for d in self._out.due(now):
            self.sock.sendto(d, self.target)
            self.stats.sent += 1
        self.seqno += 1

    def run(self, duration: float) -> None:
        """Cycle every `period` s on the wall clock for `duration` s (or until stop())."""
        next_t = time.monotonic()
        end = next_t + duration
        while not self._stop.is_set() and next_t < end:
            self.cycle()
            next_t += self.period
            while True:  # sleep to within ~0.2 ms, then spin: Python's sleep is coarse
                left = next_t - time.monotonic()
                if left <= 0:
                    break
                time.sleep(left - 2e-4 if left > 4e-4 else 0)
        self.sock.close()
