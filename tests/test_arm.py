"""The safety layer every command passes through, the servo model and the simulated arm."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong.control.arm import JointCommand, SafetyLayer, ServoConfig, ServoModel, SimulatedArm
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX, RobotMount, fk_paddle
from spikepingpong.control.strike import READY_Q


def _layer():
    s = SafetyLayer()
    s.reset(READY_Q)
    return s


def test_nan_and_inf_never_pass():
    s = _layer()
    for bad in (np.full(6, np.nan), np.r_[READY_Q[:5], np.inf]):
        out = s.filter(JointCommand(bad), now=0.0)
        assert np.all(np.isfinite(out.q)) and np.all(np.isfinite(out.qd))
        np.testing.assert_array_equal(out.q, READY_Q)
    out = s.filter(JointCommand(READY_Q, np.full(6, np.nan)), now=0.0)
    assert np.all(np.isfinite(out.qd))
    assert s.counters.rejected_nonfinite == 3


def test_limits_and_per_cycle_step_are_clamped():
    s = _layer()
    far = np.full(6, 10.0)
    out = s.filter(JointCommand(far, np.full(6, 100.0)), now=0.0)
    np.testing.assert_allclose(out.q - READY_Q, QD_MAX * s.config.period)  # one cycle's worth at full speed
    np.testing.assert_allclose(out.qd, QD_MAX)
    q = out.q
    for k in range(2000):  # keep asking: it walks to the limit and stops there
        q = s.filter(JointCommand(far), now=0.004 * k).q
    np.testing.assert_allclose(q, np.minimum(far, Q_MAX))
    assert s.counters.clamped_limits > 0 and s.counters.clamped_step > 0


def test_paddle_is_never_sent_into_the_table():
    mount = RobotMount()
    s = SafetyLayer()
    # a pose that swings the paddle over the table end and down below its surface
    low = np.radians([0.0, 40.0, 0.0, 0.0, 20.0, 0.0])
    T = fk_paddle(low, mount)
    assert abs(T[1, 3]) < 1.37 + 0.075 and T[2, 3] < 0.0
    s.reset(low - 0.001)
    out = s.filter(JointCommand(low), now=0.0)
    np.testing.assert_array_equal(out.q, low - 0.001)  # held where it was
    assert s.counters.blocked_table == 1


def test_watchdog_holds_when_commands_stop():
    s = _layer()
    s.filter(JointCommand(READY_Q + 0.001, np.full(6, 0.5)), now=1.0)
    assert s.watchdog(1.01) is None
    hold = s.watchdog(1.05)
    assert hold is not None and np.all(hold.qd == 0) and np.allclose(hold.q, READY_Q + 0.001)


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
    assert arm.safety.counters.watchdog_holds > 0
