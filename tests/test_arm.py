"""The safety layer every command passes through, the servo model and the simulated arm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikepingpong.control.arm import JointCommand, SafetyLayer, ServoConfig, ServoModel, SimulatedArm
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX, QDD_MAX, RobotMount, fk_paddle
from spikepingpong.control.strike import READY_Q


def _layer(q0=READY_Q):
    s = SafetyLayer()
    s.reset(q0, now=0.0)
    return s


def _stream(s, targets, dt=0.004, per_cycle=1, t0=0.0):
    """Submit each target (q or (q, qd)) `per_cycle` times a cycle, emit once a cycle: the wire."""
    out = []
    for k, tgt in enumerate(targets):
        t = t0 + (k + 1) * dt
        q, qd = tgt if isinstance(tgt, tuple) else (tgt, np.zeros(6))
        for _ in range(per_cycle):
            s.submit(q, qd, t)
        out.append((t, *s.emit(t)))
    return out


def _rates(wire):
    t = np.array([w[0] for w in wire])
    q = np.array([w[1] for w in wire])
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    a = np.diff(v, axis=0) / np.diff(t)[1:, None]
    return q, v, a


def test_nan_and_inf_never_pass():
    s = _layer()
    for bad in (np.full(6, np.nan), np.r_[READY_Q[:5], np.inf]):
        s.submit(bad, np.zeros(6), 0.004)
        q, qd = s.emit(0.004)
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
        np.testing.assert_array_equal(q, READY_Q)  # at rest, a refused command stops nothing: it stays
    s.submit(READY_Q, np.full(6, np.nan), 0.008)
    assert np.all(np.isfinite(s.emit(0.008)[1]))
    assert s.counters.rejected_nonfinite == 3


def test_speed_and_acceleration_are_bounded_per_unit_of_time():
    rng = np.random.default_rng(0)
    targets = [rng.uniform(Q_MIN, Q_MAX) for _ in range(40) for _ in range(10)]  # a new far target every 40 ms
    for per_cycle in (1, 7):  # bursts of 7 submissions a cycle move the arm no faster than one
        s = _layer()
        q, v, a = _rates(_stream(s, targets, per_cycle=per_cycle))
        assert np.all(np.abs(v) <= QD_MAX * (1 + 1e-9))
        assert np.all(np.abs(a) <= QDD_MAX * (1 + 1e-6))
        assert np.all((q >= Q_MIN) & (q <= Q_MAX))
    # the old per-call bound let a burst of submissions inside one cycle add up: not any more
    s = _layer()
    far = READY_Q + 0.5
    for _k in range(5):
        s.submit(far, np.zeros(6), 0.004)
        s.emit(0.004)  # the same instant: no time, no motion
    q, _ = s.emit(0.004)
    assert np.all(np.abs(q - READY_Q) <= QDD_MAX * 0.004 ** 2 + 1e-12)


def test_a_far_target_is_reached_without_overshoot_and_limits_hold():
    s = _layer()
    far = READY_Q.copy()
    far[[0, 3, 5]] = 10.0  # beyond the upper limits of the axes that turn the arm and its wrist
    q, v, _ = _rates(_stream(s, [far] * 1500))
    np.testing.assert_allclose(q[-1], np.minimum(far, Q_MAX))
    assert np.all(q <= Q_MAX + 1e-12)
    assert s.counters.clamped_limits > 0 and s.counters.clamped_motion > 0
    target = READY_Q + np.radians([30, -20, 10, 40, -30, 90])
    s = _layer()
    q, _, _ = _rates(_stream(s, [target] * 400))
    np.testing.assert_allclose(q[-1], target, atol=1e-9)
    over = (q - target) * np.sign(target - READY_Q)
    assert over.max() <= 1e-9  # never past the target


def test_speed_reference_follows_the_motion_actually_sent():
    s = _layer()
    far = READY_Q + np.radians(60.0)
    hostile_qd = np.full(6, 100.0)  # a speed reference that disagrees with the position stream
    wire = _stream(s, [(far, hostile_qd)] * 30)
    _, v, _ = _rates(wire)
    qd = np.array([w[2] for w in wire])
    assert np.all(np.abs(qd[1:] - v) <= QDD_MAX * 0.004 + 1e-9)  # within one cycle's acceleration
    s.submit(far, np.full(6, np.nan), 1.0)  # refused: the gate brakes, and qd is the braking motion
    q_prev = s.preview()[0]
    q, qd = s.emit(0.124)
    np.testing.assert_allclose(qd, (q - q_prev) / 0.004)


def _clearance_numpy(env, q):
    """Envelope.clearance written out in numpy over its surface points (the version the kernel replaced)."""
    from spikepingpong import constants as C
    from spikepingpong.control.safety import PEDESTAL_RADIUS

    p, r, distal = env.surface_points(q)
    gap = np.maximum(env._lo - p[None], p[None] - env._hi)  # (boxes, points, 3)
    d_box = np.sqrt(np.sum(np.maximum(gap, 0.0) ** 2, axis=2)) + np.minimum(gap.max(axis=2), 0.0)
    d = np.minimum(d_box.min(axis=0), p[:, 2] - C.FLOOR_Z)
    radial = np.hypot(p[:, 0] - env._pedestal_xy[0], p[:, 1] - env._pedestal_xy[1]) - PEDESTAL_RADIUS
    above = p[:, 2] - env._pedestal_top
    d_ped = np.where(above > 0, np.hypot(np.maximum(radial, 0.0), above), radial)
    return float(np.min(np.where(distal, np.minimum(d, d_ped), d) - r))


def test_the_compiled_clearance_is_the_surface_points_distance():
    env = SafetyLayer().envelope
    rng = np.random.default_rng(3)
    qs = rng.uniform(np.array(Q_MIN), np.array(Q_MAX), (3000, 6))
    got = np.array([env.clearance(q) for q in qs])
    want = np.array([_clearance_numpy(env, q) for q in qs])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert (want < 0).sum() > 50 and (want > 0.1).sum() > 50  # poses inside an obstacle and well clear of all
    assert math.isnan(env.clearance(np.array([0.0, np.nan, 0.0, 0.0, 0.0, 0.0])))  # a NaN, never a distance
    with pytest.raises(ValueError, match="6 joint angles"):
        env.clearance(np.zeros(5))


def test_a_pose_whose_clearance_is_not_a_number_is_not_clear():
    s = _layer()
    s.envelope.clearance = lambda q: float("nan")  # whatever the cause, the gate must not read it as room
    target = np.radians([60.0, 20.0, 10.0, 30.0, 60.0, 45.0])
    q, _, _ = _rates(_stream(s, [target] * 300))
    assert s.counters.blocked_envelope >= 1
    # it moves only as far as the bound from the last pose whose clearance it knows (reset's), not to the target
    assert np.max(np.abs(q[-1] - target)) > 0.2


def test_the_envelope_keeps_the_paddle_and_links_out_of_table_floor_and_pedestal():
    s = _layer()
    env = s.envelope
    assert env.clearance(READY_Q) > s.config.margin
    # the pose that swings the paddle over the table end and below its surface is refused
    low = np.radians([0.0, 40.0, 0.0, 0.0, 20.0, 0.0])
    T = fk_paddle(low, RobotMount())
    assert abs(T[1, 3]) < 1.37 + 0.075 and T[2, 3] < 0.0 and env.clearance(low) < 0
    down = np.radians([165.0, 110.0, 70.0, 0.0, -120.0, 0.0])  # turned round and folded onto its pedestal
    assert env.clearance(down) < 0
    for target in (low, down):
        s = _layer()
        q, v, a = _rates(_stream(s, [target] * 400))
        clear = [env.clearance(x) for x in q]
        assert min(clear) >= s.config.margin - 1e-6
        assert np.all(np.abs(a) <= QDD_MAX * (1 + 1e-6))  # it braked, it did not slam to a stop
        assert s.counters.blocked_envelope >= 1


def test_watchdog_counts_each_silence_once_and_brakes_to_rest():
    s = _layer()
    wire = _stream(s, [READY_Q + np.radians(20.0)] * 20)  # moving when the client falls silent
    t = wire[-1][0]
    out = [(t + 0.004 * (k + 1), *s.emit(t + 0.004 * (k + 1))) for k in range(100)]
    assert s.counters.watchdog_holds == 1  # one silence, however many cycles it lasts
    _, v, a = _rates(wire + out)
    assert np.all(np.abs(a) <= QDD_MAX * (1 + 1e-6)) and np.allclose(v[-10:], 0.0)
    s.submit(READY_Q, np.zeros(6), out[-1][0])
    s.emit(out[-1][0] + 0.004)
    for k in range(20):
        s.emit(out[-1][0] + 0.008 + 0.004 * k)
    assert s.counters.watchdog_holds == 2


def test_servo_tracks_with_its_delay_and_converges():
    cfg = ServoConfig(gain=12.0, lowpass_hz=40.0, delay=0.015)
    servo = ServoModel(np.zeros(6), cfg)
    target = np.radians([5, -5, 5, 10, -10, 20])
    servo.command(0.0, target, np.zeros(6))
    servo.advance(0.0, 0.014)
    np.testing.assert_array_equal(servo.q, 0.0)  # nothing moves before the transport delay
    servo.advance(0.014, 3.0)
    np.testing.assert_allclose(servo.q, target, atol=1e-5)
    assert np.all(np.abs(servo.qd) <= QD_MAX)


def test_simulated_arm_goes_through_the_safety_layer():
    arm = SimulatedArm()
    assert arm.joint_names[0] == "joint_1" and np.all(arm.q_min == Q_MIN)  # readable before connecting
    with pytest.raises(RuntimeError):
        arm.send_command(JointCommand(READY_Q))
    arm.connect()
    sent = arm.send_command(JointCommand(np.full(6, np.nan)))
    assert np.all(np.isfinite(sent.q))
    target = READY_Q + np.radians([10, 5, -5, 10, 5, 20])
    for _ in range(500):
        arm.send_command(JointCommand(target))
        arm.advance(0.004)
    np.testing.assert_allclose(arm.read_state().q, target, atol=np.radians(0.01))
    q_stop = arm.read_state().q
    for _ in range(100):  # silence: the watchdog holds the last commanded position
        arm.advance(0.004)
    np.testing.assert_allclose(arm.read_state().q, q_stop, atol=np.radians(0.01))
    assert arm.safety.counters.watchdog_holds == 1


def test_the_fuzzer_finds_no_violation_on_the_simulated_arm():
    from spikepingpong.bench.safety import fuzz_simulated

    r = fuzz_simulated(seed=5, cycles=1500)
    assert r["commands"] > 1500 and r["samples"] == 1500
    assert r["violations"] == 0 and r["nan_on_wire"] == 0
    assert r["max_speed_ratio"] <= 1 + 1e-6 and r["max_accel_ratio"] <= 1 + 1e-6 and r["min_clearance_mm"] >= 0
    g = r["gate"]  # the hostile stream did reach every defence
    assert g["rejected_nonfinite"] and g["clamped_limits"] and g["blocked_envelope"] and g["watchdog_holds"]


def test_the_tracking_window_never_overrides_the_speed_and_acceleration_bounds():
    """A robot moving at full speed that stops dead, and a corrupted speed estimate: the stream brakes
    within its bounds (what it cannot hold, the tracking bound catches)."""
    s = _layer()
    dt, t = 0.004, 0.0
    q_robot, wire = READY_Q.copy(), []
    target = READY_Q + np.array([2.5, 0.0, 0.0, 2.5, 0.0, 6.0])  # far: still at full speed when the robot stops
    for k in range(400):
        t += dt
        s.submit(target, np.zeros(6), t)
        moving = k < 40
        qd_meas = np.where(moving, s.preview()[1], 0.0) if k != 100 else np.full(6, -50.0)  # a bad estimate
        q, qd = s.emit(t, q_measured=q_robot, qd_measured=qd_meas)
        if moving:
            q_robot = q.copy()  # the robot follows... then stops dead
        wire.append((t, q, qd))
    q, v, a = _rates(wire)
    assert np.all(np.abs(v) <= QD_MAX * (1 + 1e-9)) and np.all(np.abs(a) <= QDD_MAX * (1 + 1e-6))
    assert s.counters.tracking_limited >= 1 and s.counters.tracking_holds == 0
    assert np.all(np.abs(q[-1] - q_robot) <= s.config.tracking_bound)  # held within the bound of the robot


@pytest.mark.parametrize("lag, gap, noise", [(11, 5, 0.0), (12, 5, 0.0), (14, 4, 0.0), (14, 6, 0.0), (9, 7, 0.0),
                                             (10, 1, 0.5), (11, 2, 0.5), (10, 5, 0.5)])
def test_a_stream_answered_in_bursts_follows_a_lagging_robot_without_a_step(lag, gap, noise):
    """An endpoint starved of CPU answers only every `gap` cycles, the robot trails its commands by `lag`
    cycles, and the speed estimated from its last two packets is off by up to `noise` of itself: the gap
    is stepped through cycle by cycle inside a window that moves at the robot's mean speed, so the stream
    never runs past the tracking bound (whose hold would be a step on the wire)."""
    from spikepingpong.bench.safety import wire_figures

    s, dt, rng = _layer(), 0.004, np.random.default_rng(lag * 100 + gap)
    far = READY_Q + np.radians([60, 40, -40, 80, 80, 100])
    sent = {0: READY_Q.copy()}  # cycle: what the wire carried then
    t_w, q_w = [0.0], [READY_Q.copy()]
    for k in range(gap, 600, gap):
        seen = [c for c in sent if c <= k - lag]
        q_robot = sent[max(seen)] if seen else READY_Q
        before = [c for c in sent if c <= k - lag - gap]
        q_prev = sent[max(before)] if before else READY_Q
        s.submit(far if (k // 150) % 2 == 0 else READY_Q, np.zeros(6), k * dt)
        qd_est = (q_robot - q_prev) / (gap * dt) * (1 + noise * rng.uniform(0, 1, 6))
        q, _ = s.emit(k * dt, q_measured=q_robot, qd_measured=qd_est)
        sent[k] = q
        t_w.append(k * dt)
        q_w.append(q)
    assert s.counters.tracking_limited >= 1  # the robot's lag did bind
    assert s.counters.tracking_holds == 0 and s.counters.tracking_returns == 0  # the window alone held it
    r = wire_figures(np.array(t_w), np.array(q_w), np.zeros((len(t_w), 6)), s.envelope)
    assert r["violations"] == 0 and r["max_speed_ratio"] <= 1 + 1e-6 and r["max_accel_ratio"] <= 1 + 1e-6


def _trailing_robot(s, lag, cycles, stop_at=None, jump_at=None, quiet_at=None):
    """The gate streaming towards a far target for a robot that trails the wire by `lag` cycles and stops
    dead at `stop_at`, or is measured 30 deg away, standing, from `jump_at`: (times, wire, measured)."""
    dt = 0.004
    far = READY_Q + np.radians([90, 60, -60, 120, 120, 150])
    wire, meas = [READY_Q.copy()], [READY_Q.copy()]
    for k in range(1, cycles):
        q_robot = wire[max(0, k - lag)] if stop_at is None or k < stop_at else meas[-1]
        if jump_at is not None and k >= jump_at:  # measured elsewhere from then on, standing still
            q_robot = meas[-1] if k > jump_at else q_robot + np.radians([30, 0, 0, 0, 0, 0])
        if quiet_at is None or k < quiet_at:  # then the client falls silent (the watchdog brakes)
            s.submit(far, np.zeros(6), k * dt)
        wire.append(s.emit(k * dt, q_measured=q_robot)[0])
        meas.append(q_robot)
    return np.arange(cycles) * dt, np.array(wire), np.array(meas)


def test_a_robot_that_stops_dead_behind_a_leading_stream_is_returned_to_without_a_step():
    """The stream leads a robot at full speed near the window's edge; the robot stops dead (it is
    stopped, or its references came in a burst). No braking keeps the stream within the tracking bound:
    it returns to the robot within its speed and acceleration bounds, never by a jump."""
    from spikepingpong.bench.safety import wire_figures

    s = _layer()
    t, wire, meas = _trailing_robot(s, lag=11, cycles=160, stop_at=60)
    bound = s.config.tracking_bound
    lead = np.abs(wire - meas)
    assert np.any(lead[:60] > 0.7 * bound)  # the lead was near the window's edge when the robot stopped
    assert s.counters.tracking_returns == 1 and s.counters.tracking_holds == 0
    r = wire_figures(t, wire, np.zeros_like(wire), s.envelope)
    assert r["violations"] == 0 and r["max_speed_ratio"] <= 1 + 1e-6 and r["max_accel_ratio"] <= 1 + 1e-6
    braking = QD_MAX ** 2 / (2 * QDD_MAX)  # rad: the farthest a full-speed stream runs on while it brakes
    assert np.all(lead <= bound + braking)
    assert np.all(lead[-1] <= 0.8 * bound + 1e-9)  # back inside the window round the stopped robot


def test_a_return_goes_on_when_the_client_falls_silent():
    """The robot stops dead behind a leading stream and the client falls silent at once: the watchdog's
    braking alone would leave the command parked beyond the bound of a stuck robot; the return takes it
    back into the window round the robot, within the bounds."""
    from spikepingpong.bench.safety import wire_figures

    s = _layer()
    t, wire, meas = _trailing_robot(s, lag=11, cycles=200, stop_at=60, quiet_at=61)
    assert s.counters.tracking_returns == 1 and s.counters.tracking_holds == 0 and s.counters.watchdog_holds == 1
    r = wire_figures(t, wire, np.zeros_like(wire), s.envelope)
    assert r["violations"] == 0
    assert np.all(np.abs(wire[-1] - meas[-1]) <= 0.8 * s.config.tracking_bound + 1e-9)


def test_a_measurement_that_jumps_beyond_the_bound_holds_the_measured_pose():
    s = _layer()
    t, wire, meas = _trailing_robot(s, lag=3, cycles=80, jump_at=50)
    assert s.counters.tracking_holds == 1 and s.counters.tracking_returns == 0
    assert np.allclose(wire[50], meas[50])  # a desynchronisation: the measured pose, at once


def test_the_compiled_servo_step_is_the_servo_model_written_out():
    """ServoModel.advance (a compiled step) against the model written out with numpy, exactly: commands
    that saturate the speed limit and drive joints into their limits included."""
    from spikepingpong.control.arm import ServoConfig, ServoModel
    from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX

    cfg = ServoConfig()
    rng = np.random.default_rng(11)
    q0 = Q_MAX - 0.02  # beside the upper limits, so that some references lie beyond them
    servo = ServoModel(q0, cfg)
    q, qd = q0.copy(), np.zeros(6)
    refs: list[tuple[float, np.ndarray, np.ndarray]] = []
    ref = (q.copy(), np.zeros(6))
    alpha = 1.0 - math.exp(-2 * math.pi * cfg.lowpass_hz * 1e-3)
    at_limit = 0
    for k in range(600):
        t = k * 1e-3
        if k % 4 == 0:  # a command every EGM cycle: far beyond the limits now and then
            q_ref = q + rng.normal(0, 0.3 if k % 40 else 2.0, 6)
            qd_ref = rng.normal(0, 1.0, 6)
            servo.command(t, q_ref, qd_ref)
            refs.append((t + cfg.delay, q_ref, qd_ref))
        while refs and refs[0][0] <= t + 1e-12:
            _, a, b = refs.pop(0)
            ref = (a, b)
        demand = np.clip(cfg.gain * (ref[0] - q) + ref[1], -QD_MAX, QD_MAX)
        qd = qd + alpha * (demand - qd)
        q = np.clip(q + 1e-3 * qd, Q_MIN, Q_MAX)
        qd = np.where((q <= Q_MIN) | (q >= Q_MAX), 0.0, qd)
        servo.advance(t, 1e-3)
        assert np.array_equal(servo.q, q) and np.array_equal(servo.qd, qd), k
        at_limit += int(np.any(q == Q_MAX))
    assert at_limit > 0  # a joint limit was met on the way


def test_the_servo_takes_a_copy_of_six_joints_or_refuses():
    servo = ServoModel(np.zeros(6), ServoConfig())
    with pytest.raises(ValueError, match="6 joint positions"):
        servo.command(0.0, np.zeros(5), np.zeros(6))  # the compiled step would read past its end
    for bad_speed in (np.zeros(5), np.zeros((6, 1))):
        with pytest.raises(ValueError, match="6 speeds"):
            servo.command(0.0, np.full(6, 0.3), bad_speed)
    servo.advance(0.0, 0.05)
    assert np.all(servo.q == 0.0)  # a refused reference is not queued
    ref = np.full(6, 0.1)
    servo.command(0.0, ref, np.zeros(6))
    ref[:] = 5.0  # the caller reuses its buffer: the reference already sent stays as it was
    servo.advance(0.0, 0.2)
    assert np.all(np.abs(servo.q - 0.1) < 0.02)
