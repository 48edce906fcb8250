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

import logging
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
from spikepingpong.control.arm import (
    EGM_PERIOD,
    Arm,
    ArmFault,
    ArmState,
    JointCommand,
    SafetyLayer,
    ServoConfig,
    ServoModel,
)
from spikepingpong.control.kinematics import QD_MAX

log = logging.getLogger("spikepingpong.egm")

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
    """What the endpoint saw. The faults (foreign, restarts_refused, implausible, and the gate's
    tracking_holds and tracking_returns) are also logged as they happen, at most once a second each."""

    received: int = 0
    answered: int = 0
    malformed: int = 0
    foreign: int = 0  # datagrams from any address but the robot's: never answered, never acted on
    stale: int = 0  # older than the newest already seen (reordered), dropped
    superseded: int = 0  # drained behind a newer one in the same poll
    restarts: int = 0  # restarts accepted after RESTART_CONFIRM consistent packets
    restarts_refused: int = 0  # restart (or re-sync) claims that the robot's own stream contradicted
    implausible: int = 0  # packets whose joints jumped further than the arm can move: not believed
    held_by_state: int = 0
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))  # the newest replies

    def faults(self) -> dict[str, int]:
        return {"foreign": self.foreign, "restarts_refused": self.restarts_refused,
                "implausible": self.implausible, "malformed": self.malformed}


RESTART_CONFIRM = 5  # consecutive, self-consistent packets before a restart claim is believed
REORDER_WINDOW = 32  # packets: a seqno this far behind the newest is a reordered one, not a restart
CONTINUITY_CYCLES = 4  # the most cycles of motion a seqno gap may account for
CONTINUITY_SLACK = math.radians(0.5)  # rad: the feedback's own noise and rounding


class _Loud:
    """Rate-limited warnings: at most one line a second per kind of fault, with the count since."""

    def __init__(self) -> None:
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}

    def __call__(self, kind: str, message: str) -> None:
        now = time.monotonic()
        self._count[kind] = self._count.get(kind, 0) + 1
        if now - self._last.get(kind, -math.inf) >= 1.0:
            log.warning("EGM %s (%d in the last second): %s", kind, self._count[kind], message)
            self._last[kind], self._count[kind] = now, 0


class EgmEndpoint:
    """The PC's side of EGM: a UDP socket on `port` that answers the robot's EgmRobot packets.

    It serves one robot: `robot_host` (and `robot_port`, if given) from its configuration, or else the
    first address whose datagram is a valid EgmRobot, and only that address afterwards. A restart (the
    seqno back to 0) is believed only after RESTART_CONFIRM consecutive packets whose joints are
    continuous with each other; a packet whose joints jump further than the arm can move is not
    believed. Until then the gate brakes and holds. Every command on the wire comes out of the safety
    gate (safety.py), within its tracking bound of the measured joints.

    What this does not defend against: a sender that forges the robot's own source address and
    outruns its packets. EGM is unauthenticated UDP: run it on a network that only the PC and the
    controller share (README).

    Thread-safe: `set_command` may be called from the control loop while `serve` runs in its own
    thread. `host` defaults to 127.0.0.1; give "0.0.0.0" to face a real controller.
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", safety: SafetyLayer | None = None,
                 send_speed: bool = True, robot_host: str | None = None, robot_port: int | None = None,
                 wire_tap: list[tuple[float, bytes]] | None = None):
        if robot_port is not None and robot_host is None:
            raise ValueError("EgmEndpoint: robot_port needs robot_host")
        if robot_port is not None and not 0 < robot_port < 65536:
            raise ValueError(f"EgmEndpoint: robot_port must be 1-65535, got {robot_port}")
        self._peer_host = None if robot_host is None else _resolve(robot_host)
        self._peer_port = robot_port
        self._peer: tuple | None = None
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
        self._latest: RobotPacket | None = None
        self._candidate: list[RobotPacket] = []
        self._qd_estimate = np.zeros(6)
        self._last_seqno: int | None = None
        self._epoch = 0.0  # s: the wire clock is epoch + seqno * period (the robot's own cycles)
        self._wire_t = 0.0
        self._seq_out = 0
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fault: BaseException | None = None
        self._loud = _Loud()
        self._tap = wire_tap
        self.first_packet = threading.Event()

    # --- the control loop's side ---------------------------------------------------------------
    def set_command(self, cmd: JointCommand) -> JointCommand:
        """Submit the command to stream from now on to the gate; returns what is on the wire now.

        The gate runs under the endpoint's lock: the network thread emits from it and resets it."""
        self._check_alive()
        with self._lock:
            if self._latest is None:
                raise RuntimeError("EgmEndpoint: no robot packet yet; the robot's position is unknown")
            self.safety.submit(cmd.q, cmd.qd, time.monotonic())
            q, qd = self.safety.preview()
        return JointCommand(q, qd)

    def _check_alive(self) -> None:
        if self._fault is not None:
            raise ArmFault(f"EGM endpoint thread died ({type(self._fault).__name__}: {self._fault}); "
                           "nothing reaches the robot, which stops on its own EGM timeout") from self._fault
        if self._thread is not None and not self._thread.is_alive() and not self._stop.is_set():
            raise ArmFault("EGM endpoint thread is not running; nothing reaches the robot")

    def latest(self) -> RobotPacket | None:
        with self._lock:
            return self._latest

    def velocity_estimate(self) -> np.ndarray:
        """Joint speeds (6,) rad/s from the last two robot packets (EGM feedback carries none)."""
        with self._lock:
            return self._qd_estimate.copy()

    @property
    def peer(self) -> tuple | None:
        """The robot's address, once known."""
        return self._peer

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

    def _is_peer(self, addr: tuple) -> bool:
        if self._peer_host is not None:  # configured: that host (from any port, unless one is given)
            return addr[0] == self._peer_host and (self._peer_port is None or addr[1] == self._peer_port)
        if self._peer is not None:  # learned: exactly that address
            return addr[:2] == self._peer[:2]
        return True  # no robot yet, none configured: the first valid EgmRobot names it

    def _continuous(self, a: RobotPacket, b: RobotPacket) -> bool:
        """Could the arm have gone from packet a's joints to packet b's in the cycles between them?"""
        gap = b.seqno - a.seqno
        if gap < 1:
            return False
        reach = QD_MAX * min(gap, CONTINUITY_CYCLES) * EGM_PERIOD * 1.25 + CONTINUITY_SLACK
        return bool(np.all(np.abs(np.radians(b.q_deg - a.q_deg)) <= reach))

    def _classify(self, pkt: RobotPacket) -> str:
        """Fold one packet from the robot's address into the state: 'ok' (it moves the stream on),
        'held' (a restart or re-sync claim being verified), 'stale'. Under the lock."""
        latest, last = self._latest, self._last_seqno
        if latest is None or last is None:
            self._adopt(pkt, first=True)
            return "ok"
        cand = self._candidate
        if cand and pkt.seqno == cand[-1].seqno + 1 and self._continuous(cand[-1], pkt):
            cand.append(pkt)
            if len(cand) >= RESTART_CONFIRM:
                self.stats.restarts += 1
                log.warning("EGM restart accepted after %d consistent packets (seqno %d)", len(cand), pkt.seqno)
                self._adopt(pkt, first=True)
                return "ok"
            return "held"
        if pkt.seqno > last:
            if self._continuous(latest, pkt):
                if cand:
                    self.stats.restarts_refused += 1
                    self._loud("restart refused", f"a claim at seqno {cand[0].seqno} was contradicted by the "
                                                  f"robot's stream at seqno {pkt.seqno}")
                    self._candidate = []
                self._adopt(pkt)
                return "ok"
            self.stats.implausible += 1
            self._loud("implausible packet", f"seqno {pkt.seqno}: joints jumped "
                                             f"{np.abs(pkt.q_deg - latest.q_deg).max():.1f} deg in "
                                             f"{pkt.seqno - last} cycles; not believed")
            self._candidate = [pkt]  # believed only if the robot keeps saying so (a re-sync)
            return "held"
        if pkt.seqno == 0 or last - pkt.seqno > REORDER_WINDOW:
            if cand:
                self.stats.restarts_refused += 1
            self._loud("restart claim", f"seqno {pkt.seqno} after {last}: holding until it is confirmed")
            self._candidate = [pkt]
            return "held"
        self.stats.stale += 1
        return "stale"

    def _adopt(self, pkt: RobotPacket, first: bool = False) -> None:
        """Take pkt as the robot's newest state; `first` (connect, restart, re-sync): the gate restarts
        at rest at its joints, forgetting any submission."""
        q_meas = np.radians(pkt.q_deg)
        if first:
            self._epoch = self._wire_t + EGM_PERIOD - pkt.seqno * EGM_PERIOD
            self._qd_estimate = np.zeros(6)
            self._candidate = []
            self.safety.reset(q_meas, self._epoch + pkt.seqno * EGM_PERIOD)
        elif self._latest is not None and pkt.tm_ms > self._latest.tm_ms:
            self._qd_estimate = np.radians(pkt.q_deg - self._latest.q_deg) / ((pkt.tm_ms - self._latest.tm_ms) / 1e3)
        self._latest, self._last_seqno = pkt, pkt.seqno

    def _command(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """The sample to answer with, from the gate. Under the lock."""
        pkt = self._latest
        assert pkt is not None
        q_meas = np.radians(pkt.q_deg)
        if kind == "held":  # a claim under verification: brake and hold, one cycle at a time
            self._wire_t += EGM_PERIOD
            return self.safety.emit(self._wire_t, stop=True)
        self._wire_t = max(self._wire_t, self._epoch + pkt.seqno * EGM_PERIOD)
        if not pkt.may_move:
            self.stats.held_by_state += 1
            self.safety.reset(q_meas, self._wire_t)
            return q_meas, np.zeros(6)
        c = self.safety.counters
        holds, limited, returns = c.tracking_holds, c.tracking_limited, c.tracking_returns
        out = self.safety.emit(self._wire_t, q_measured=q_meas, client_now=time.monotonic(),
                               qd_measured=self._qd_estimate)
        if c.tracking_holds > holds:
            self._loud("tracking bound", "the measured joints jumped beyond the tracking bound of the command; "
                                         "holding the measured pose")
        if c.tracking_returns > returns:
            self._loud("tracking return", "the robot fell behind the stream beyond the tracking bound faster than "
                                          "the stream could brake (late replies?): returning to it smoothly")
        if c.tracking_limited > limited:
            self._loud("tracking window", "the robot and its commands are a whole tracking window apart: the "
                                          "command is held to it (a slow or stuck axis?)")
        return out

    def poll_once(self) -> bool:
        """Receive what is queued, fold the robot's packets into the state, answer the newest. True if
        it answered."""
        batch = self._drain()
        kind, addr, t_arrival, n = None, None, 0.0, 0
        with self._lock:
            for data, a, t in batch:
                self.stats.received += 1
                if not self._is_peer(a):
                    self.stats.foreign += 1
                    self._loud("foreign peer", f"datagram from {a[0]}:{a[1]} ignored (serving {self._peer})")
                    continue
                try:
                    pkt = decode_robot(data)
                except EgmProtocolError:
                    self.stats.malformed += 1
                    continue
                if self._peer is None:
                    self._peer = a
                    log.info("EGM robot at %s:%d", a[0], a[1])
                k = self._classify(pkt)
                if k != "stale":
                    kind, addr, t_arrival, n = k, a, t, n + 1
            if kind is None or addr is None:
                return False
            self.stats.superseded += n - 1
            q, qd = self._command(kind)
            self._seq_out += 1
            data = encode_sensor(self._seq_out, int((time.monotonic() - self._t0) * 1000), np.degrees(q),
                                 np.degrees(qd) if self.send_speed else None)
            if self._tap is not None:
                self._tap.append((self._wire_t, data))
        self._sock.sendto(data, addr)
        self.stats.answered += 1
        self.stats.latencies_s.append(time.time() - t_arrival)
        if not self.first_packet.is_set():
            self.first_packet.set()
        return True

    def serve(self, duration: float | None = None) -> None:
        """Answer robot packets until stop() (or for `duration` s). An exception ends the thread and is
        kept: set_command then raises ArmFault instead of accepting commands nobody sends."""
        end = math.inf if duration is None else time.monotonic() + duration
        try:
            while not self._stop.is_set() and time.monotonic() < end:
                self.poll_once()
        except Exception as exc:  # the thread must not die silently: kept, logged, and raised to the loop
            self._fault = exc
            log.error("EGM endpoint thread died: %s: %s", type(exc).__name__, exc)

    def start(self) -> None:
        self._thread = threading.Thread(target=self.serve, name="egm-endpoint", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self._sock.close()


def _resolve(host: str) -> str:
    try:
        return socket.gethostbyname(host)
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"EGM robot host {host!r} does not resolve ({exc})") from None


class EgmArm(Arm):
    """The real robot (or the fake controller) over EGM: commands are streamed by a background thread
    that answers every robot packet with a sample from the safety gate; `send_command` submits to it."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", connect_timeout: float = 5.0,
                 safety: SafetyLayer | None = None, robot_host: str | None = None, robot_port: int | None = None):
        super().__init__(safety)
        self._port, self._host, self._timeout = port, host, connect_timeout
        self._robot = (robot_host, robot_port)
        self.endpoint: EgmEndpoint | None = None

    @property
    def is_connected(self) -> bool:
        return self.endpoint is not None

    def connect(self) -> None:
        ep = EgmEndpoint(self._port, self._host, self.safety, robot_host=self._robot[0], robot_port=self._robot[1])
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

    def _submit(self, cmd: JointCommand) -> JointCommand:
        assert self.endpoint is not None
        return self.endpoint.set_command(cmd)

    def faults(self) -> dict[str, int]:
        """The endpoint's fault counts and the gate's tracking holds (for summary.json)."""
        if self.endpoint is None:
            return {}
        c = self.safety.counters
        return {**self.endpoint.stats.faults(), "tracking_holds": c.tracking_holds,
                "tracking_returns": c.tracking_returns, "tracking_limited": c.tracking_limited,
                "restarts": self.endpoint.stats.restarts}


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
                 period: float = EGM_PERIOD, record: bool = False):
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
        # with `record`: every command taken, as (time s, commanded joints rad, the servo's joints rad)
        self.commands: list[tuple[float, np.ndarray, np.ndarray]] | None = [] if record else None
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
            if self.commands is not None:
                self.commands.append((now - self._t0, np.radians(q_deg), self.servo.q.copy()))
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
