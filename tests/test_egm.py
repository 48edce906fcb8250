"""EGM: golden datagrams checked field by field, bad datagrams, and loopback sessions on 127.0.0.1."""

from __future__ import annotations

import os
import random
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from spikepingpong.control.arm import JointCommand
from spikepingpong.control.egm import (
    EgmEndpoint,
    EgmProtocolError,
    FakeRobot,
    NetworkImpairment,
    decode_robot,
    decode_sensor,
    encode_robot,
    encode_sensor,
)

sys.path.insert(0, str(Path(__file__).parent / "golden"))
from make_egm_golden import CASES  # noqa: E402

GOLDEN = Path(__file__).parent / "golden" / "egm"


# --- an independent reader of the protobuf wire format, for checking field by field -------------
def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def wire_fields(buf: bytes) -> list[tuple[int, int, object]]:
    """[(field number, wire type, value)]: value an int (varint), bytes (length-delimited) or float."""
    out, i = [], 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(buf, i)
        elif wt == 1:
            v = struct.unpack_from("<d", buf, i)[0]
            i += 8
        elif wt == 2:
            n, i = _varint(buf, i)
            v = buf[i:i + n]
            i += n
        else:
            raise AssertionError(f"unexpected wire type {wt}")
        out.append((num, wt, v))
    return out


def only(fields, num):
    (v,) = [v for n, _, v in fields if n == num]
    return v


def doubles(buf: bytes) -> list[float]:
    f = wire_fields(buf)
    assert all(n == 1 and wt == 1 for n, wt, _ in f), "repeated doubles must be unpacked: one tag 0x09 each"
    return [v for _, _, v in f]


@pytest.mark.parametrize("name", sorted(CASES))
def test_encoder_reproduces_the_golden_bytes(name):
    assert CASES[name]() == (GOLDEN / name).read_bytes()


def test_sensor_golden_field_by_field():
    top = wire_fields((GOLDEN / "sensor_speed.bin").read_bytes())
    assert [n for n, _, _ in top] == [1, 2, 3]  # header, planned, speedRef
    header = wire_fields(only(top, 1))
    assert header == [(1, 0, 7), (2, 0, 1234), (3, 0, 3)]  # seqno, tm (ms), mtype CORRECTION
    planned = wire_fields(only(top, 2))
    assert doubles(only(planned, 1)) == [10.0, -20.0, 30.5, -40.0, 50.0, -60.25]  # joints, degrees
    speed = wire_fields(only(top, 3))
    assert doubles(only(speed, 1)) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    top2 = wire_fields((GOLDEN / "sensor_nospeed.bin").read_bytes())
    assert [n for n, _, _ in top2] == [1, 2]


def test_robot_golden_field_by_field():
    top = wire_fields((GOLDEN / "robot_running.bin").read_bytes())
    nums = [n for n, _, _ in top]
    assert nums == [1, 2, 3, 4, 5, 6, 8]  # header feedBack planned motorState mciState convergence rapid
    assert wire_fields(only(top, 1)) == [(1, 0, 42), (2, 0, 168), (3, 0, 2)]  # mtype DATA
    fb = wire_fields(only(top, 2))
    assert doubles(only(fb, 1)) == [0.5, -25.0, 15.0, 1.0, 60.0, 359.0]
    assert wire_fields(only(top, 4)) == [(1, 0, 1)]  # MOTORS_ON
    assert wire_fields(only(top, 5)) == [(1, 0, 3)]  # MCI_RUNNING
    assert wire_fields(only(top, 8)) == [(1, 0, 2)]  # RAPID_RUNNING
    pkt = decode_robot((GOLDEN / "robot_running.bin").read_bytes())
    assert pkt.seqno == 42 and pkt.may_move
    off = decode_robot((GOLDEN / "robot_motors_off.bin").read_bytes())
    assert not off.motors_on and not off.mci_running and not off.rapid_running and not off.may_move


def test_round_trip_and_refusals():
    seq, q, qd = decode_sensor(encode_sensor(3, 12, np.arange(6.0), np.ones(6)))
    assert seq == 3 and list(q) == list(range(6)) and list(qd) == [1.0] * 6
    with pytest.raises(EgmProtocolError, match="finite"):
        encode_sensor(1, 1, [0, 0, np.nan, 0, 0, 0])
    with pytest.raises(EgmProtocolError, match="finite"):
        encode_sensor(1, 1, np.zeros(6), [0, np.inf, 0, 0, 0, 0])
    for bad in (b"", b"\xff\xff\xff", b"\x0a\x05\x08", os.urandom(64), b"\x00" * 3000,
                encode_robot(1, 1, np.zeros(6))[:-5]):
        with pytest.raises(EgmProtocolError):
            decode_robot(bad)


def _session(duration, ep, robot_kwargs=None, command=None):
    robot = FakeRobot(port=ep.port, **(robot_kwargs or {}))
    th = threading.Thread(target=robot.run, args=(duration,), daemon=True)
    th.start()
    assert ep.first_packet.wait(5.0)
    end = time.monotonic() + duration
    while time.monotonic() < end and th.is_alive():
        if command is not None:
            ep.set_command(command(np.radians(ep.latest().q_deg)))
        time.sleep(0.004)
    th.join(timeout=5.0)
    return robot


@pytest.fixture
def endpoint():
    ep = EgmEndpoint(port=0)  # 127.0.0.1, a free port
    ep.start()
    yield ep
    ep.stop()


def test_loopback_session_converges_within_a_tenth_of_a_degree(endpoint):
    target = {}

    def cmd(q_meas):
        target.setdefault("q", q_meas + np.radians([5.0, -4.0, 6.0, 10.0, -8.0, 20.0]))
        return JointCommand(target["q"])

    robot = _session(2.5, endpoint, command=cmd)
    err = np.degrees(np.abs(robot.servo.q - target["q"]))
    assert err.max() < 0.1
    st = endpoint.stats
    assert robot.stats.sent >= 500  # 250 Hz for over 2 s
    # every packet was answered or superseded by a newer one drained with it (the reply rate itself
    # is a benchmark figure, `bench egm`: a loaded test machine delays the endpoint's thread)
    assert st.answered + st.superseded + st.stale == st.received - st.malformed
    assert st.answered >= 0.8 * robot.stats.sent


def test_malformed_datagrams_are_counted_and_dropped(endpoint):
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(1)
    good = encode_robot(5, 20, np.zeros(6))
    bad = [b"", b"\x01", good[:-3], good[:7], b"\xff" * 40, bytes(rng.getrandbits(8) for _ in range(300)),
           b"\x0a" * 2000, encode_sensor(1, 1, np.zeros(6))]
    for d in bad:
        junk.sendto(d, ("127.0.0.1", endpoint.port))
    junk.sendto(good, ("127.0.0.1", endpoint.port))
    junk.settimeout(2.0)
    reply, _ = junk.recvfrom(65536)  # the valid packet is still answered
    seq, q, _ = decode_sensor(reply)
    assert seq >= 1 and np.allclose(q, 0.0)
    deadline = time.monotonic() + 2.0
    while endpoint.stats.received < len(bad) + 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert endpoint.stats.malformed >= len(bad) - 1  # the EgmSensor may parse as an EgmRobot without feedback
    junk.close()


def test_nan_command_never_reaches_the_wire_and_silence_holds(endpoint):
    sent = []

    def cmd(q_meas):
        return JointCommand(np.full(6, np.nan)) if len(sent) % 2 else JointCommand(q_meas + 0.001)

    robot = FakeRobot(port=endpoint.port)
    th = threading.Thread(target=robot.run, args=(1.0,), daemon=True)
    th.start()
    assert endpoint.first_packet.wait(5.0)
    for _ in range(60):
        out = endpoint.set_command(cmd(np.radians(endpoint.latest().q_deg)))
        sent.append(out)
        assert np.all(np.isfinite(out.q)) and np.all(np.isfinite(out.qd))
        time.sleep(0.004)
    q_before = robot.servo.q.copy()
    th.join(timeout=5.0)  # the controller falls silent for the rest of the second: the endpoint holds
    assert endpoint.safety.counters.rejected_nonfinite > 0
    assert robot.stats.bad_replies == 0
    assert endpoint.safety.counters.watchdog_holds > 0
    assert np.degrees(np.abs(robot.servo.q - q_before)).max() < 1.0


def test_restart_and_state_flags(endpoint):
    robot = FakeRobot(port=endpoint.port)
    for _ in range(5):
        robot.cycle()
        time.sleep(0.004)
    assert endpoint.first_packet.wait(2.0)
    robot.restart()  # a rebooted controller counts from 0 again
    for _ in range(5):
        robot.cycle()
        time.sleep(0.004)
    robot.motors_on = False
    for _ in range(5):
        robot.cycle()
        time.sleep(0.004)
    deadline = time.monotonic() + 2.0
    while endpoint.stats.held_by_state == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert endpoint.stats.restarts == 1
    assert endpoint.stats.held_by_state >= 1
    robot.stop()
    robot.sock.close()


def test_impaired_network_still_converges(endpoint):
    target = {}

    def cmd(q_meas):
        target.setdefault("q", q_meas + np.radians([3.0, 3.0, -3.0, 5.0, 5.0, -5.0]))
        return JointCommand(target["q"])

    net = NetworkImpairment(delay=0.003, loss=0.05, reorder=0.05)
    robot = _session(2.5, endpoint, {"network": net, "seed": 3}, command=cmd)
    assert np.degrees(np.abs(robot.servo.q - target["q"])).max() < 0.1
    assert endpoint.stats.stale + endpoint.stats.superseded > 0  # reordering was seen and handled


def test_egm_arm_against_the_fake_controller():
    from spikepingpong.control.egm import EgmArm

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    robot = FakeRobot(port=port)
    th = threading.Thread(target=robot.run, args=(2.0,), daemon=True)
    th.start()
    arm = EgmArm(port=port, connect_timeout=3.0)
    arm.connect()
    try:
        q0 = arm.read_state().q
        target = q0 + np.radians([2.0, 0.0, 0.0, 0.0, 0.0, 4.0])
        for _ in range(250):
            sent = arm.send_command(JointCommand(target))
            time.sleep(0.004)
        np.testing.assert_allclose(sent.q, target)
        state = arm.read_state()
        assert np.degrees(np.abs(state.q - target)).max() < 0.1
    finally:
        arm.disconnect()
        robot.stop()
        th.join(timeout=3.0)


def test_egm_arm_says_when_no_robot_answers():
    from spikepingpong.control.egm import EgmArm

    arm = EgmArm(port=0, connect_timeout=0.2)
    with pytest.raises(TimeoutError, match="no EGM packet"):
        arm.connect()


# --- security: one peer, restarts verified, commands near the measured robot (one forged datagram
# --- used to move the arm 89 degrees) -------------------------------------------------------------
def _hold_still(ep, robot, seconds, during=None):
    """The control loop holding the arm where it stands (set_command at its present pose every 4 ms)
    for `seconds`, with `during(k)` called each cycle; the fake robot runs in its own thread."""
    th = threading.Thread(target=robot.run, args=(seconds + 1.0,), daemon=True)
    th.start()
    assert ep.first_packet.wait(5.0)
    q_hold = np.radians(ep.latest().q_deg)
    end, k = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        ep.set_command(JointCommand(q_hold))
        if during is not None:
            during(k)
        k += 1
        time.sleep(0.004)
    robot.stop()
    th.join(timeout=5.0)
    return q_hold


def _assert_commands_near_robot(robot, ep, q_hold, deg=0.5):
    """Every command the robot took stayed within the gate's tracking bound of its own joints, and
    near where the loop holds it."""
    assert robot.commands, "the robot took no commands"
    bound = ep.safety.config.tracking_bound
    for _, q_cmd, q_servo in robot.commands:
        assert np.all(np.abs(q_cmd - q_servo) <= bound + 1e-9)
        assert np.degrees(np.abs(q_cmd - q_hold)).max() < deg


def test_a_forged_restart_from_another_socket_moves_nothing_and_gets_no_reply(endpoint):
    robot = FakeRobot(port=endpoint.port, record=True)
    robot_addr = robot.sock.getsockname()
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.1", 0))
    forger.settimeout(0.0)
    target = ("127.0.0.1", endpoint.port)

    def attack(k):
        if k == 20:  # the reported attack: a "restart" with joint 1 turned by +90 degrees
            q = np.degrees(np.radians(endpoint.latest().q_deg)) + [90.0, 0, 0, 0, 0, 0]
            forger.sendto(encode_robot(0, 0, q), target)
        elif k == 30:  # plausible seqnos, then nonsense
            last = endpoint.latest()
            for j in range(1, 6):
                forger.sendto(encode_robot(last.seqno + j, last.tm_ms + 4 * j, last.q_deg + [45.0, 0, 0, 0, 0, 0]),
                              target)
        elif k == 40:
            for d in (encode_robot(1, 1, [np.nan] * 6), encode_robot(1, 1, [1e6] * 6), b"\x0a" * 3000,
                      encode_robot(2, 2, np.zeros(6))[:-4]):
                forger.sendto(d, target)

    q_hold = _hold_still(endpoint, robot, 0.5, attack)
    with pytest.raises(BlockingIOError):
        forger.recvfrom(65536)  # nothing came back to the forger
    forger.close()
    st = endpoint.stats
    assert st.foreign >= 10 and st.restarts == 0 and st.answered > 50
    assert endpoint.peer == robot_addr
    _assert_commands_near_robot(robot, endpoint, q_hold)


def test_a_restart_claimed_from_the_robots_own_address_is_verified_not_obeyed(endpoint):
    robot = FakeRobot(port=endpoint.port, record=True)
    target = ("127.0.0.1", endpoint.port)

    def spoof(k):
        last = endpoint.latest()
        if k == 20:  # one packet, as if the controller restarted, 90 degrees away
            robot.sock.sendto(encode_robot(0, 0, last.q_deg + [90.0, 0, 0, 0, 0, 0]), target)
        elif k == 40:  # a plausible seqno (a few cycles on), but joints the arm cannot have reached by then
            robot.sock.sendto(encode_robot(last.seqno + 3, last.tm_ms + 12, last.q_deg + [0, 0, 30.0, 0, 0, 0]),
                              target)

    q_hold = _hold_still(endpoint, robot, 0.5, spoof)
    st = endpoint.stats
    assert st.restarts == 0 and st.restarts_refused >= 1 and st.implausible >= 1
    _assert_commands_near_robot(robot, endpoint, q_hold)


def test_a_real_restart_is_accepted_after_consistent_packets(endpoint):
    robot = FakeRobot(port=endpoint.port)
    for _ in range(50):
        robot.cycle()
        time.sleep(0.004)
    robot.restart()
    for _k in range(3):
        robot.cycle()
        time.sleep(0.004)
    time.sleep(0.05)
    assert endpoint.stats.restarts == 0  # three packets are a claim, not yet a restart
    for _k in range(5):
        robot.cycle()
        time.sleep(0.004)
    deadline = time.monotonic() + 2.0
    while endpoint.stats.restarts == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert endpoint.stats.restarts == 1 and endpoint.stats.restarts_refused == 0
    robot.stop()
    robot.sock.close()


def test_a_configured_robot_address_is_the_only_one_served():
    robot = FakeRobot(port=0)
    rport = robot.sock.getsockname()[1]
    ep = EgmEndpoint(port=0, robot_host="127.0.0.1", robot_port=rport + 1 if rport < 65535 else rport - 1)
    ep.start()
    try:
        robot.target = ("127.0.0.1", ep.port)
        for _ in range(10):
            robot.cycle()
            time.sleep(0.004)
        time.sleep(0.05)
        assert not ep.first_packet.is_set() and ep.stats.foreign == 10 and robot.stats.replies == 0
    finally:
        ep.stop()
        robot.sock.close()
    with pytest.raises(ValueError, match="does not resolve"):
        EgmEndpoint(port=0, robot_host="not.a.host.invalid")


def test_commands_stay_within_the_tracking_bound_of_a_robot_that_does_not_follow():
    from spikepingpong.bench.safety import wire_figures

    tap = []
    ep = EgmEndpoint(port=0, wire_tap=tap)
    ep.start()
    robot = FakeRobot(port=ep.port, record=True)
    robot.servo.command = lambda *a, **k: None  # a stuck axis: the robot takes commands but never moves
    th = threading.Thread(target=robot.run, args=(1.5,), daemon=True)
    th.start()
    try:
        assert ep.first_packet.wait(5.0)
        q0 = np.radians(ep.latest().q_deg)
        for _ in range(200):
            ep.set_command(JointCommand(q0 + np.radians(60.0)))
            time.sleep(0.004)
    finally:
        robot.stop()
        th.join(timeout=5.0)
        ep.stop()
    c = ep.safety.counters
    assert c.tracking_limited >= 1 and c.tracking_holds == 0  # held back smoothly, not slammed
    bound = ep.safety.config.tracking_bound
    assert all(np.all(np.abs(q_cmd - q_servo) <= bound + 1e-9) for _, q_cmd, q_servo in robot.commands)
    wire = [decode_sensor(d) for _, d in tap]
    t = np.array([w for w, _ in tap])
    q = np.radians([w[1] for w in wire])
    qd = np.radians([w[2] for w in wire])
    fig = wire_figures(t, q, qd, ep.safety.envelope)
    assert fig["violations"] == 0 and fig["max_accel_ratio"] <= 1 + 1e-6  # the stream never stepped


def test_a_dead_endpoint_thread_refuses_commands(endpoint, monkeypatch):
    from spikepingpong.control.arm import ArmFault

    robot = FakeRobot(port=endpoint.port)
    robot.cycle()
    assert endpoint.first_packet.wait(2.0)

    def boom():
        raise OSError("network is down")

    monkeypatch.setattr(endpoint, "poll_once", boom)
    endpoint._thread.join(timeout=2.0)
    with pytest.raises(ArmFault, match="network is down"):
        endpoint.set_command(JointCommand(np.radians(endpoint.latest().q_deg)))
    robot.sock.close()


def test_the_fuzzer_finds_no_violation_over_egm_with_a_forger():
    from spikepingpong.bench.safety import fuzz_egm

    r = fuzz_egm(seed=2, seconds=1.5)
    assert r["commands"] > 200 and r["samples"] > 150
    assert r["violations"] == 0 and r["nan_on_wire"] == 0 and r["restarts_accepted"] == 0
    assert r["foreign"] == r["forged_datagrams"] > 0
    assert r["spoofed_datagrams"] > 0 and r["restart_claims_refused"] > 0  # the robot's own address, spoofed
    # the robot took every command within the tracking bound of its joints, unless it fell behind faster
    # than the stream could brake (a starved process: the gate then returns to it, at most its braking
    # distance beyond the bound, never by a jump)
    from spikepingpong.control.kinematics import QD_MAX, QDD_MAX
    from spikepingpong.control.safety import SafetyConfig

    braking = float(np.max(QD_MAX ** 2 / (2 * QDD_MAX) / SafetyConfig().tracking_bound))
    assert r["max_tracking_ratio"] <= (1.0 if r["gate"]["tracking_returns"] == 0 else 1.0 + braking)
    assert r["gate"]["tracking_holds"] == 0  # no measurement the endpoint believed was a jump


def test_a_configured_robot_host_is_served_from_a_new_port_after_a_verified_restart():
    ep = EgmEndpoint(port=0, robot_host="127.0.0.1")
    ep.start()
    try:
        first = FakeRobot(port=ep.port)
        for _ in range(20):
            first.cycle()
            time.sleep(0.004)
        first.sock.close()
        again = FakeRobot(port=ep.port)  # the controller restarted and sends from another port
        for _ in range(20):
            again.cycle()
            time.sleep(0.004)
        deadline = time.monotonic() + 2.0
        while ep.stats.restarts == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert ep.stats.foreign == 0 and ep.stats.restarts == 1 and again.stats.replies > 5
        again.sock.close()
    finally:
        ep.stop()
