"""The model-based stroke planner: its compiled flights agree with the rollout, its orientation with the
strike planner's, its strokes land the rollout's ball on every target, and the controller executes the
stroke and swing speed it returns."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.control.planner import Incoming, PlannerConfig, StrokePlanner, _orient_kernel
from spikepingpong.control.strike import stroke_orientation
from spikepingpong.physics import DEFAULT, BallState, EventKind, PaddleState, simulate
from spikepingpong.physics.landing import first_landing, fly_to_plane, return_landing


def _returns(n, seed=0):
    rng = np.random.default_rng(seed)
    p = np.c_[rng.uniform(-0.3, 0.3, n), np.full(n, -1.55), rng.uniform(0.1, 0.35, n)]
    v = np.c_[rng.uniform(-1, 1, n), rng.uniform(3, 7, n), rng.uniform(0.5, 4.0, n)]
    return p, v, rng.normal(0, 80, (n, 3))


def test_first_landing_is_the_rollouts_first_bounce():
    p, v, w = _returns(60)
    got = first_landing(p, v, w, DEFAULT, dt=0.004)
    r = simulate(BallState(p, v, w), DEFAULT, 2.0, 1e-3)
    has, t, pt = r.events.first(EventKind.TABLE, len(p))
    net = r.events.first(EventKind.NET, len(p))[0]
    ok = has & ~net & (np.abs(pt[:, 0]) <= C.HALF_WIDTH) & (pt[:, 1] > 0)  # over the net to the far half
    assert ok.sum() > 10
    np.testing.assert_allclose(got["xy"][ok], pt[ok, :2], atol=1e-6)
    np.testing.assert_allclose(got["t"][ok], t[ok], atol=1e-6)
    # the height over the net's plane, against the rollout's own record of it
    rec = simulate(BallState(p[ok], v[ok], w[ok]), DEFAULT, 2.0, 1e-3, stop_y=0.0, stop_dir=1.0)
    plane = rec.events.of(EventKind.PLANE)
    np.testing.assert_allclose(got["z_net"][ok][plane.ball], plane.p[:, 2], atol=1e-6)


def test_fly_to_plane_bounces_like_the_rollout():
    rng = np.random.default_rng(1)
    n = 40
    p = np.c_[rng.uniform(-0.3, 0.3, n), np.full(n, 1.0), rng.uniform(0.2, 0.4, n)]
    v = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-7, -4, n), rng.uniform(-1, 1, n)]
    w = rng.normal(0, 60, (n, 3))
    r = simulate(BallState(p, v, w), DEFAULT, 2.0, 1e-3, stop_y=C.HITTING_PLANE_Y, stop_dir=-1.0)
    plane, net = r.events.of(EventKind.PLANE), r.events.first(EventKind.NET, n)[0]
    checked = 0
    for i in range(n):
        got = fly_to_plane(p[i], v[i], w[i], DEFAULT, C.HITTING_PLANE_Y)
        j = np.flatnonzero(plane.ball == i)
        if net[i]:
            continue  # fly_to_plane does not model the net
        assert (got is None) == (len(j) == 0)
        if got is not None:
            t, pp, vv, ww, bounces = got
            np.testing.assert_allclose(pp, plane.p[j[0]], atol=1e-8)
            np.testing.assert_allclose(vv, plane.v_in[j[0]], atol=1e-8)
            np.testing.assert_allclose(ww, plane.w_out[j[0]], atol=1e-7)
            assert bounces == r.events.count(EventKind.TABLE, n)[i]
            checked += 1
    assert checked > 10


def test_the_compiled_orientation_is_the_strike_planners():
    pl = StrokePlanner()
    S = np.random.default_rng(2).uniform(-40, 90, (25, 3))
    R = np.empty((25, 3, 3))
    _orient_kernel(S, pl._pre, pl._axes, R)
    for s, r in zip(S, R, strict=True):
        np.testing.assert_allclose(r, stroke_orientation(s, pl.config.strike.mount), atol=1e-12)


def test_return_landing_is_racket_contact_then_the_flight():
    from spikepingpong.physics import racket_contact

    ball = Incoming(np.array([0.1, C.HITTING_PLANE_Y, 0.25]), np.array([0.2, -4.0, 0.3]), np.array([90.0, 5.0, -3.0]))
    S = np.array([[15.0, 60.0, 0.0], [10.0, 50.0, 12.0], [20.0, 65.0, -15.0]])
    R = np.stack([stroke_orientation(s, PlannerConfig().strike.mount) for s in S])
    speeds = np.array([1.2, 0.9, 1.5])
    got = return_landing(ball.p, ball.v, ball.w, R, speeds, DEFAULT, dt=0.002)
    for k in range(3):
        n = R[k][:, 2]
        pad = PaddleState(ball.p[None] - C.BALL_RADIUS * n, R[k][None], speeds[k] * n[None],
                          np.zeros((1, 3)))
        res = racket_contact(ball.p[None], ball.v[None], ball.w[None], pad, DEFAULT)
        ref = first_landing(ball.p[None], res.v, res.w, DEFAULT, dt=0.002)
        assert got["hit"][k] and res.hit[0]
        np.testing.assert_allclose(got["xy"][k], ref["xy"][0], atol=1e-12)


@pytest.mark.parametrize("target", list(C.TARGETS))
def test_the_plan_lands_the_rollouts_ball_on_the_target(target):
    """Closed loop through the rollout (its racket event and flight), not the planner's own functions."""
    s0 = BallState(np.array([-0.05, -1.2, 0.27]), np.array([0.1, -4.2, 0.1]), np.array([110.0, 4.0, 0.0]))
    r0 = simulate(s0, DEFAULT, 1.0, 1e-3, stop_y=C.HITTING_PLANE_Y, stop_dir=-1.0)
    at = r0.events.of(EventKind.PLANE)
    T, ball = float(at.t[0]), Incoming(at.p[0], at.v_in[0], at.w_out[0])
    pl = StrokePlanner()
    plan = pl.plan(ball, target)
    assert plan.feasible and plan.miss_m < 0.01
    R = stroke_orientation(plan.stroke_deg, pl.config.strike.mount)
    n = R[:, 2]
    # the paddle reaches the contact pose (face centre at the ball's contact point) exactly at T
    face_at_T = ball.p - C.BALL_RADIUS * n
    pad = PaddleState((face_at_T - plan.swing_speed * n * T)[None], R[None], plan.swing_speed * n[None],
                      np.zeros((1, 3)))
    r = simulate(s0, DEFAULT, 2.0, 1e-3, paddle=pad)
    racket = r.events.of(EventKind.RACKET)
    assert len(racket.t) == 1 and abs(racket.t[0] - T) < 2e-3
    tb = r.events.of(EventKind.TABLE)
    first = tb.p[np.argmin(tb.t)]
    assert np.hypot(*(first[:2] - np.asarray(C.TARGETS[target]))) < 0.02


def test_plans_cross_the_net_in_the_band_and_still_land_on_the_target():
    """The landing leaves two of the four planned values free; the band (net_margin_m, net_ceiling_m)
    keeps the return off both fragile ends (a skim over the net, a steep lob) without moving the landing."""
    rng = np.random.default_rng(5)
    balls = [Incoming(np.array([rng.uniform(-0.25, 0.25), C.HITTING_PLANE_Y, rng.uniform(0.18, 0.32)]),
                      np.array([rng.uniform(-0.5, 0.5), rng.uniform(-5.0, -3.5), rng.uniform(-0.5, 1.0)]),
                      np.array([rng.uniform(60, 150), rng.uniform(-10, 10), rng.uniform(-10, 10)]))
             for _ in range(6)]
    cfg = PlannerConfig()
    need = C.NET_HEIGHT + cfg.params.ball_radius + cfg.net_margin_m
    unbounded = StrokePlanner(PlannerConfig(net_margin_m=0.0, net_ceiling_m=5.0))
    pl, outside = StrokePlanner(cfg), 0
    for ball in balls:
        for target in C.TARGETS:
            pl.reset()
            unbounded.reset()
            plan = pl.plan(ball, target)
            assert plan.feasible and plan.miss_m < 0.01
            assert need - 0.003 <= plan.z_net <= cfg.net_ceiling_m + 0.003
            free = unbounded.plan(ball, target)
            outside += not (need <= free.z_net <= cfg.net_ceiling_m)
    assert outside >= 3  # without the band these balls are returned outside it


@pytest.mark.parametrize("p, v, w", [((0.35, 0.33), (0.48, -3.73, 0.12), (139.0, 12.5, 12.3)),
                                     ((-0.34, 0.35), (-0.43, -3.61, 0.23), (154.0, -20.8, 3.2))])
def test_a_ball_high_and_wide_is_struck_with_a_tilt_the_arm_reaches(p, v, w):
    """High at the table's corner, the stroke the landing asks for is beyond the arm's reach, and so is
    every blend of it towards the prior's mean: the face tilt moves to where the arm reaches the ball, and
    the twist and the swing speed take the return to the target again (development seed 9100's
    shapes)."""
    from spikepingpong.control.strike import contact_pose

    ball = Incoming(np.array([p[0], C.HITTING_PLANE_Y, p[1]]), np.array(v), np.array(w))
    pl = StrokePlanner()
    for target in C.TARGETS:
        pl.reset()
        plan = pl.plan(ball, target)
        assert plan.feasible
        n = stroke_orientation(plan.stroke_deg, pl.config.strike.mount)[:, 2]
        contact_pose(ball.p - C.BALL_RADIUS * n, plan.stroke_deg, pl.config.strike.mount)  # raises if out of reach
        x, y = plan.landing_xy
        assert 0 < y < C.HALF_LENGTH and abs(x) < C.HALF_WIDTH  # over the net, onto the opponent's half
        if target in "AB":  # the near targets are still reached from that tilt (the far ones need a steeper one)
            assert plan.miss_m < 0.05
        again = pl.plan(ball, target, np.r_[plan.stroke_deg, plan.swing_speed])  # a re-plan: the held tilt
        assert again.feasible and abs(again.miss_m - plan.miss_m) < 0.02


def test_an_unreachable_target_is_approached_not_promised():
    pl = StrokePlanner(PlannerConfig(plan_speed=False, speed_bounds=(0.6, 2.0)))
    ball = Incoming(np.array([0.0, C.HITTING_PLANE_Y, 0.2]), np.array([0.0, -4.0, 0.0]), np.array([100.0, 0.0, 0.0]))
    plan = pl.plan(ball, (0.0, 3.0))  # far beyond the table's end
    assert plan.miss_m > 0.5 and np.isfinite(plan.stroke_deg).all()
    assert plan.swing_speed == pytest.approx(pl.config.strike.swing_speed)


def test_the_controller_strikes_with_the_policys_swing_speed_and_asks_a_revising_policy_again():
    from spikepingpong.control.strike import swing_velocity
    from spikepingpong.perception.calibration import Intrinsics
    from spikepingpong.perception.system1 import system1_predict
    from spikepingpong.runtime.controller import Controller, ControllerConfig
    from spikepingpong.sim.camera import CameraConfig

    calls = []

    class Revising:
        revise = True

        def __call__(self, ctx):
            calls.append(ctx.t)
            return np.array([15.0, 60.0, 2.0 * len(calls), 1.6])

    cfg = CameraConfig()
    ctl = Controller(Intrinsics(cfg.K, np.zeros(5), cfg.width, cfg.height), np.eye(4), ControllerConfig(swing_s=0.32),
                     stroke_policy=Revising())
    for k in range(10):
        ctl._hist.append((np.array([0.05, 0.3 - 0.07 * k, 0.25]), np.array([0.0, -4.0, 0.3])))
    pred = system1_predict(np.array([0.05, -0.2, 0.25]), np.array([0.0, -4.0, 0.3]), 0.0)
    now = pred.time - 0.3  # inside the swing window: the swing itself is planned
    assert ctl._maybe_plan(pred, None, now, ctl._context(pred, now)), ctl.skip_reason
    assert ctl.swing_speed == 1.6 and ctl.plan is not None
    n = ctl.face_normal
    np.testing.assert_allclose(ctl.plan.qd_contact, swing_velocity(ctl.plan.q_contact, ctl.config.strike.mount, 1.6),
                               atol=1e-9)
    assert len(calls) == 1
    moved = type(pred)(pred.point + np.array([0.01, 0.0, 0.0]), pred.time, pred.rebounds, True)
    assert ctl._maybe_plan(moved, None, now + 0.017, ctl._context(moved, now + 0.017))
    assert len(calls) == 2 and ctl.revisions == 1 and ctl.stroke[2] == 4.0
    assert not np.allclose(ctl.face_normal, n)
