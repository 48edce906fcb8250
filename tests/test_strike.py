"""Strike planning: accepted trajectories respect the limits and arrive on time; strokes aim the ball."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, T_TOOL0_PADDLE, RobotMount, fk_paddle, jacobian
from spikepingpong.control.strike import (
    DEFAULT_STROKE_DEG,
    READY_Q,
    StrikeConfig,
    StrikeInfeasible,
    Unreachable,
    contact_pose,
    plan_strike,
    stroke_orientation,
    swing_duration,
    swing_velocity,
)
from spikepingpong.physics import DEFAULT, BallState, EventKind, PaddleState, Status, racket_contact, simulate
from spikepingpong.sim import make_scenario

CFG = StrikeConfig()


def _check_plan(plan, hit, t_now, available):
    dt = 1e-3
    ts = np.arange(0.0, plan.approach.duration + 1e-12, dt)
    q, qd, qdd = (np.array(a) for a in zip(*(plan.approach.at_time(t) for t in ts), strict=True))
    tol = 1 + 1e-6
    assert np.all(q >= Q_MIN - 1e-9) and np.all(q <= Q_MAX + 1e-9)
    assert np.all(np.abs(qd) <= np.array(CFG.max_velocity) * tol)
    assert np.all(np.abs(qdd) <= np.array(CFG.max_acceleration) * tol)
    jerk = np.diff(qdd, axis=0) / dt
    assert np.all(np.abs(jerk) <= np.array(CFG.max_jerk) * tol + 1e-6)
    assert abs(plan.t_hit - (t_now + available)) < 1e-3  # arrives within 1 ms of the hit time
    q_hit, qd_hit, _ = plan.at(plan.t_hit)
    np.testing.assert_allclose(q_hit, plan.q_contact, atol=1e-9)
    np.testing.assert_allclose(qd_hit, plan.qd_contact, atol=1e-9)
    np.testing.assert_allclose(fk_paddle(q_hit, CFG.mount)[:3, 3], hit, atol=1e-7)  # the centre on the point
    q_end, qd_end, _ = plan.at(plan.t_end + 1.0)
    np.testing.assert_allclose(q_end, READY_Q, atol=1e-7)  # and back to the ready pose
    np.testing.assert_allclose(qd_end, 0.0, atol=1e-7)


def test_every_accepted_plan_respects_the_limits_and_the_hit_time():
    rng = np.random.default_rng(0)
    accepted = skipped = 0
    for _ in range(60):
        hit = np.array([rng.uniform(-0.35, 0.35), C.HITTING_PLANE_Y, rng.uniform(0.05, 0.35)])
        stroke = np.array(DEFAULT_STROKE_DEG) + rng.uniform([-10, -10, -20], [10, 10, 20])
        available = rng.uniform(0.15, 0.6)
        t_now = rng.uniform(0, 5)
        try:
            plan = plan_strike(hit, t_now + available, stroke, t_now=t_now, q_now=READY_Q)
        except StrikeInfeasible:
            skipped += 1
            continue
        accepted += 1
        _check_plan(plan, hit, t_now, available)
    assert accepted >= 30 and skipped >= 1  # both outcomes are exercised


def test_too_late_is_skipped_not_hit_late():
    hit = np.array([0.25, C.HITTING_PLANE_Y, 0.1])
    with pytest.raises(StrikeInfeasible, match="ms"):
        plan_strike(hit, 0.05, t_now=0.0, q_now=READY_Q)
    with pytest.raises(StrikeInfeasible, match="too late"):
        plan_strike(hit, -0.01, t_now=0.0, q_now=READY_Q)
    with pytest.raises(StrikeInfeasible, match="workspace"):
        plan_strike(np.array([1.5, C.HITTING_PLANE_Y, 0.2]), 1.0, t_now=0.0, q_now=READY_Q)
    with pytest.raises(ValueError):
        plan_strike(np.array([np.nan, -1.57, 0.2]), 1.0, t_now=0.0, q_now=READY_Q)


def test_swing_duration_is_the_shortest_approach_plan_strike_accepts():
    hit = np.array([0.1, C.HITTING_PLANE_Y, 0.25])
    rng = np.random.default_rng(3)
    for k in range(4):  # from rest and from a moving arm
        q0 = np.asarray(READY_Q) + rng.uniform(-0.3, 0.3, 6)
        qd0 = None if k == 0 else rng.uniform(-1.0, 1.0, 6)
        d = swing_duration(hit, q_now=q0, qd_now=qd0)
        assert 0.05 < d < 1.0
        plan = plan_strike(hit, d + 1e-4, t_now=0.0, q_now=q0, qd_now=qd0)
        assert plan.approach.duration == pytest.approx(d + 1e-4, abs=1e-3)
        with pytest.raises(StrikeInfeasible, match="the arm needs"):
            plan_strike(hit, d - 0.005, t_now=0.0, q_now=q0, qd_now=qd0)
    # out of reach is its own kind of infeasible, from both
    far = np.array([1.5, C.HITTING_PLANE_Y, 0.2])
    with pytest.raises(Unreachable):
        swing_duration(far, q_now=READY_Q)
    with pytest.raises(Unreachable):
        plan_strike(far, 1.0, t_now=0.0, q_now=READY_Q)


def test_default_stroke_is_the_reference_orientation():
    R = stroke_orientation(DEFAULT_STROKE_DEG, RobotMount())
    assert R[1, 2] > 0.85  # face normal towards +y (the opponent)
    q = contact_pose(np.array([0.0, C.HITTING_PLANE_Y, 0.2]), DEFAULT_STROKE_DEG, RobotMount())
    np.testing.assert_allclose(np.degrees(q[[2, 4, 5]]), DEFAULT_STROKE_DEG, atol=1e-6)


def test_swing_moves_the_paddle_along_its_normal():
    q = contact_pose(np.array([0.1, C.HITTING_PLANE_Y, 0.15]), (20, 55, 10), RobotMount())
    qd = swing_velocity(q, RobotMount(), 1.2)
    T = fk_paddle(q, RobotMount())
    v = RobotMount().T_world_base[:3, :3] @ jacobian(q, T_TOOL0_PADDLE)[:3] @ qd
    np.testing.assert_allclose(v, 1.2 * T[:3, 2], atol=1e-9)


def test_random_strokes_reach_all_four_target_regions():
    """Random strokes around 15 +- 10, 60 +- 10, 0 +- 20 deg, through the physics' racket model."""
    mount = RobotMount()
    shots = make_scenario("launcher-center-v0").shots(160, rng=0)
    incoming = simulate(shots.state, DEFAULT, 1.5, stop_y=C.HITTING_PLANE_Y)
    rng = np.random.default_rng(0)
    p_out, v_out, w_out = [], [], []
    for i in np.flatnonzero(incoming.final.status == Status.PLANE):
        hit = incoming.final.p[i]
        stroke = rng.uniform([5, 50, -20], [25, 70, 20])
        try:
            q = contact_pose(hit, stroke, mount)
        except StrikeInfeasible:
            continue
        qd = swing_velocity(q, mount, CFG.swing_speed)
        T = fk_paddle(q, mount)
        J = jacobian(q, T_TOOL0_PADDLE)
        R_wb = mount.T_world_base[:3, :3]
        paddle = PaddleState(T[None, :3, 3], T[None, :3, :3], (R_wb @ J[:3] @ qd)[None], (R_wb @ J[3:] @ qd)[None])
        ball = hit + C.BALL_RADIUS * T[:3, 2]  # touching the face at its centre
        res = racket_contact(ball[None], incoming.final.v[i][None], incoming.final.w[i][None], paddle, DEFAULT)
        assert res.hit[0]
        p_out.append(ball)
        v_out.append(res.v[0])
        w_out.append(res.w[0])
    back = simulate(BallState(np.array(p_out), np.array(v_out), np.array(w_out)), DEFAULT, 2.0)
    has, _, p = back.events.first(EventKind.TABLE, len(p_out))
    regions = [C.region_of(x, y) for x, y in p[has, :2]]
    counts = {r: regions.count(r) for r in C.TARGET_NAMES}
    assert all(counts[r] >= 3 for r in C.TARGET_NAMES), counts


def test_the_follow_through_keeps_the_contact_velocity_then_retreats_smoothly():
    from spikepingpong.control.strike import READY_Q, StrikeConfig, plan_strike

    cfg = StrikeConfig(follow_through_s=0.04)
    hit = np.array([0.05, -1.57, 0.22])
    plan = plan_strike(hit, 0.4, t_now=0.0, q_now=READY_Q, config=cfg)
    assert plan.follow_s == pytest.approx(0.04)
    for dt in (0.0, 0.01, 0.04):
        q, qd, qdd = plan.at(plan.t_hit + dt)
        np.testing.assert_allclose(qd, plan.qd_contact, atol=1e-9)
        np.testing.assert_allclose(q, plan.q_contact + plan.qd_contact * dt, atol=1e-6)
    q1, qd1, _ = plan.at(plan.t_hit + 0.04 + 1e-6)  # the retreat starts where the follow-through ends
    np.testing.assert_allclose(q1, plan.q_contact + 0.04 * plan.qd_contact, atol=1e-5)
    np.testing.assert_allclose(qd1, plan.qd_contact, atol=1e-3)
    q_end, qd_end, _ = plan.at(plan.t_end + 1.0)
    np.testing.assert_allclose(q_end, READY_Q, atol=1e-6)
    assert np.allclose(qd_end, 0.0, atol=1e-9)
    none = plan_strike(hit, 0.4, t_now=0.0, q_now=READY_Q)
    assert none.follow_s == 0.0 and none.t_end < plan.t_end


def _swing_under_way():
    hit = np.array([0.05, -1.57, 0.22])
    return hit, plan_strike(hit, 0.4, t_now=0.0, q_now=READY_Q)


def test_a_late_correction_meets_the_new_contact_state_within_the_gates_limits():
    from spikepingpong.control.kinematics import QDD_MAX
    from spikepingpong.control.strike import LATE_CORRECTION_JERK_FACTOR, correct_strike

    hit, base = _swing_under_way()
    t0 = base.t_hit - 0.09
    new_hit, new_t = hit + np.array([0.003, 0.0, -0.002]), base.t_hit + 0.002
    plan = correct_strike(base, new_hit, new_t, DEFAULT_STROKE_DEG, t_now=t0)
    assert plan.t_start == t0 and plan.t_hit == new_t
    for t in (0.1, t0 - 0.01, t0):  # the swing as it was, up to the correction's start ...
        for a, b in zip(plan.at(t), base.at(t), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-9)
    for a, b in zip(plan._swing(np.array([t0])), base.sample(np.array([t0])), strict=True):  # ... the formula too
        np.testing.assert_allclose(a, b, atol=1e-12)
    for a, b, tol in zip(plan.at(t0 + 1e-6), base.at(t0 + 1e-6), (1e-9, 1e-6, 1e-3), strict=True):  # continuous
        np.testing.assert_allclose(a, b, atol=tol)
    # the velocity and acceleration are the derivatives of the position (central differences inside the swing)
    h = 1e-5
    for t in np.linspace(t0 + 0.005, new_t - 0.005, 7):
        (qm, qdm, _), (q, qd, qdd), (qp, qdp, _) = plan.at(t - h), plan.at(t), plan.at(t + h)
        np.testing.assert_allclose((qp - qm) / (2 * h), qd, atol=1e-6)
        np.testing.assert_allclose((qdp - qdm) / (2 * h), qdd, atol=2e-4)
    q_c, qd_c, qdd_c = plan.at(new_t)  # the new contact state at the new hit time
    np.testing.assert_allclose(q_c, contact_pose(new_hit, DEFAULT_STROKE_DEG, CFG.mount), atol=1e-9)
    np.testing.assert_allclose(qd_c, plan.qd_contact, atol=1e-9)
    np.testing.assert_allclose(qdd_c, 0.0, atol=1e-6)
    np.testing.assert_allclose(fk_paddle(q_c, CFG.mount)[:3, 3], new_hit, atol=1e-7)
    assert not np.allclose(q_c, base.q_contact, atol=1e-4)  # it did move
    ts = np.arange(t0, new_t, 1e-3)
    q, qd, qdd = (np.array(a) for a in zip(*(plan.at(t) for t in ts), strict=True))
    assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
    assert np.all(np.abs(qd) <= np.array(CFG.max_velocity) + 1e-9)
    assert np.all(np.abs(qdd) <= QDD_MAX + 1e-6)
    jerk = np.abs(np.diff(qdd, axis=0)) / 1e-3
    assert np.all(jerk <= np.array(CFG.max_jerk) * LATE_CORRECTION_JERK_FACTOR * 1.01)
    q_end, qd_end, _ = plan.at(plan.t_end + 1.0)  # and back to the ready pose
    np.testing.assert_allclose(q_end, READY_Q, atol=1e-6)
    np.testing.assert_allclose(qd_end, 0.0, atol=1e-9)
    # a correction of a correction: from its own state, to another contact
    again = correct_strike(plan, new_hit + np.array([-0.001, 0.0, 0.001]), new_t, DEFAULT_STROKE_DEG,
                           t_now=new_t - 0.05)
    for a, b in zip(again.at(new_t - 0.06), plan.at(new_t - 0.06), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(fk_paddle(again.at(new_t)[0], CFG.mount)[:3, 3],
                               new_hit + np.array([-0.001, 0.0, 0.001]), atol=1e-7)


def test_a_late_correction_is_refused_where_the_limits_or_the_time_do_not_allow_it():
    from spikepingpong.control.strike import correct_strike

    hit, base = _swing_under_way()
    t0 = base.t_hit - 0.06
    with pytest.raises(StrikeInfeasible, match="limit"):  # 8 cm in 60 ms: beyond the arm's acceleration
        correct_strike(base, hit + np.array([0.08, 0.0, 0.0]), base.t_hit, DEFAULT_STROKE_DEG, t_now=t0)
    with pytest.raises(StrikeInfeasible, match="moved"):  # the hit time moved 30 ms
        correct_strike(base, hit, base.t_hit + 0.03, DEFAULT_STROKE_DEG, t_now=t0)
    with pytest.raises(StrikeInfeasible, match="too late"):
        correct_strike(base, hit, base.t_hit, DEFAULT_STROKE_DEG, t_now=base.t_hit - 0.01)
    with pytest.raises(StrikeInfeasible, match="under way"):  # not before the swing, nor after its hit
        correct_strike(base, hit, base.t_hit, DEFAULT_STROKE_DEG, t_now=base.t_hit + 0.01)
    with pytest.raises(StrikeInfeasible, match="finite"):
        correct_strike(base, hit, float("nan"), DEFAULT_STROKE_DEG, t_now=t0)
    with pytest.raises(StrikeInfeasible, match="under way"):
        correct_strike(base, hit, base.t_hit, DEFAULT_STROKE_DEG, t_now=base.t_start - 0.01)
    # the acceleration allowed follows the configured limit (here half of the default's)
    soft = StrikeConfig(max_acceleration=tuple(np.asarray(CFG.max_acceleration) / 2))
    nudge = hit + np.array([0.004, 0.0, -0.003])
    correct_strike(base, nudge, base.t_hit, DEFAULT_STROKE_DEG, t_now=base.t_hit - 0.09)
    with pytest.raises(StrikeInfeasible, match="acceleration"):
        correct_strike(base, nudge, base.t_hit, DEFAULT_STROKE_DEG, t_now=base.t_hit - 0.09, config=soft)


def test_a_chain_of_late_corrections_asks_the_first_swing_once_per_sample():
    from spikepingpong.control.strike import correct_strike

    hit, base = _swing_under_way()
    calls = []
    original = base.at

    def counted(t):
        calls.append(t)
        return original(t)

    base.at = counted  # type: ignore[method-assign]
    plan, t = base, base.t_hit - 0.1
    for i in range(8):  # a correction on each frame, each from the one before (at most 8)
        plan = correct_strike(plan, hit + np.array([0.0005 * (i + 1), 0.0, 0.0]), base.t_hit, DEFAULT_STROKE_DEG,
                              t_now=t)
        t += 0.008
    calls.clear()
    q = plan.at(base.t_hit - 0.01)[0]
    assert len(calls) == 1  # (each correction's contact offsets are fixed when it is made)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(fk_paddle(plan.at(base.t_hit)[0], CFG.mount)[:3, 3], hit + [0.004, 0.0, 0.0],
                               atol=1e-7)
    assert plan.depth == 8
    with pytest.raises(StrikeInfeasible, match="corrected 8 times"):
        correct_strike(plan, hit, base.t_hit, DEFAULT_STROKE_DEG, t_now=t)
