"""The controller's ways of not leaving a reachable ball to a paddle at rest: a crossing just outside the
workspace is met at its edge; a first swing that cannot reach its speed in time is planned with the stroke
the waiting pose was planned for, or slower; a face centre out of the arm's reach is moved off the aim in
the face's plane; and the swing starts early where waiting would leave the moving arm too little time."""

from __future__ import annotations

import numpy as np
import pytest

import spikepingpong.runtime.controller as ctl
from spikepingpong.control.kinematics import fk_paddle
from spikepingpong.control.strike import READY_Q, StrikeInfeasible, Unreachable, contact_pose
from spikepingpong.perception.system1 import HitPrediction, NoHit
from spikepingpong.runtime.controller import SWING_FALLBACK_SPEEDS, Controller, ControllerConfig
from spikepingpong.sim.camera import RgbdCamera, calibrated_camera


@pytest.fixture(scope="module")
def pose():
    intr, T, _ = calibrated_camera(RgbdCamera())
    return intr, T


def _controller(pose, **kw) -> Controller:
    c = Controller(*pose, ControllerConfig(**kw))
    c.reset(READY_Q, "A", np.random.default_rng(0))
    return c


def test_a_crossing_just_outside_the_workspace_is_met_at_its_edge(pose, monkeypatch):
    c = _controller(pose)
    ws = c.config.workspace
    outside = {"x": ws.x_max + 0.03}

    def raw(state):
        return HitPrediction(np.array([outside["x"], -1.57, 0.2]), 0.5, 1, False, NoHit.OUTSIDE)

    monkeypatch.setattr(c, "_predict_raw", raw)
    p = c._predict(None)
    assert p.hittable and p.point[0] == pytest.approx(ws.x_max) and p.point[2] == pytest.approx(0.2)
    outside["x"] = ws.x_max + 0.08  # farther than the margin: still skipped
    assert not c._predict(None).hittable
    c2 = _controller(pose, reach_margin_m=0.0)
    monkeypatch.setattr(c2, "_predict_raw", raw)
    outside["x"] = ws.x_max + 0.01
    assert not c2._predict(None).hittable  # the margin can be switched off


def test_a_first_swing_that_cannot_reach_its_speed_is_planned_slower(pose, monkeypatch):
    c = _controller(pose)
    c.stroke, c.swing_speed = np.array([15.0, 60.0, 0.0]), 1.5
    c._stroke_R = ctl.stroke_orientation(c.stroke, c.config.strike.mount)
    c.move = object()  # a waiting pose is in force, no swing yet
    asked = []
    real = ctl.plan_strike

    def plan(*a, swing_speed=None, **k):
        asked.append(swing_speed)
        if swing_speed > 1.3:
            raise StrikeInfeasible("the arm needs 230 ms, only 200 ms are left")
        return real(*a, swing_speed=swing_speed, **k)

    monkeypatch.setattr(ctl, "plan_strike", plan)
    pred = HitPrediction(np.array([0.0, -1.57, 0.2]), 0.5, 1, True, None)
    kept = (c.stroke.copy(), 1.5, c._stroke_R.copy(), None, None, 0)
    face = pred.point - 0.02 * c._stroke_R[:, 2]
    c._charge = 0.001
    swing, ready = c._plan_swing(pred, np.zeros(2), face, kept, 0.0, 0.001)
    assert asked == [1.5, 1.5 * SWING_FALLBACK_SPEEDS[0]] and c.swing_speed == pytest.approx(1.2)
    assert c.swing_fallbacks == 1 and np.linalg.norm(swing.qd_contact) > 0
    # the fallback was charged as a plan of its own, and starts once it is computed
    assert ready == pytest.approx(0.001 + c.config.compute.plan_s)
    assert swing.t_start == pytest.approx(ready + c.config.command_lead_s)
    # a re-plan of a swing already in force is never weakened: it keeps its swing
    c.plan, asked[:] = swing, []
    c.swing_speed = 1.5
    with pytest.raises(StrikeInfeasible):
        c._plan_swing(pred, np.zeros(2), face, kept, 0.0, 0.0)
    assert asked == [1.5]


def _reach_edge(c: Controller, x: float, stroke, behind: float = 0.0) -> float:
    """The height (m) of a ball at (x, -1.57, z) above which the paddle's centre cannot be put on it (or
    `behind` m behind that along the normal) in the stroke's orientation (bisection on the IK): the arm's
    reach, which the workspace box only approximates."""
    n = ctl.stroke_orientation(stroke, c.config.strike.mount)[:, 2]

    def ok(z: float) -> bool:
        try:
            contact_pose(np.array([x, -1.57, z]) - (0.02 + behind) * n, stroke, c.config.strike.mount)
            return True
        except StrikeInfeasible:
            return False

    lo, hi = 0.15, c.config.workspace.z_max + 0.1
    assert ok(lo) and not ok(hi)
    for _ in range(30):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _out_of_reach(c: Controller, stroke, behind: float = 0.0) -> HitPrediction:
    """A ball inside the workspace box whose contact at the paddle's centre (or the pose `behind` m behind
    it) is 1.2 cm above the arm's reach."""
    c.stroke, c._stroke_R = stroke, ctl.stroke_orientation(stroke, c.config.strike.mount)
    x = c.config.workspace.x_max - 0.02
    z = _reach_edge(c, x, stroke, behind) + 0.012
    assert c.config.workspace.contains(x, z)
    return HitPrediction(np.array([x, -1.57, z]), 0.5, 1, True, None)


def test_a_swing_out_of_reach_at_the_centre_meets_the_ball_off_the_centre(pose):
    c = _controller(pose)
    stroke = np.array([15.0, 60.0, 0.0])
    pred = _out_of_reach(c, stroke)
    R = c._stroke_R
    face = pred.point - 0.02 * R[:, 2]
    with pytest.raises(Unreachable):  # the centre itself is out of reach
        ctl.plan_strike(face, 0.5, stroke, t_now=0.0, q_now=np.asarray(READY_Q), config=c.config.strike)
    c.move = object()  # a waiting pose is in force, no swing yet
    kept = (stroke.copy(), None, R.copy(), None, None, 0)
    c._charge = 0.0
    swing, ready = c._plan_swing(pred, np.zeros(2), face, kept, 0.0, 0.0)
    shift = c.reach_shift
    # met off the centre: moved in the face's plane by one of the configured shifts; the paddle's centre is
    # there at contact; the aim stays the ball's; the shift is recorded in the face frame (System 2's labels
    # add it back); the attempt was charged and the swing starts once it is computed
    assert abs(shift @ R[:, 2]) < 1e-9
    assert min(abs(np.linalg.norm(shift) - d) for d in c.config.reach_shifts_m) < 1e-9
    np.testing.assert_allclose(fk_paddle(swing.q_contact, c.config.strike.mount)[:3, 3], face + shift, atol=1e-6)
    assert c._fallback_aim is None
    np.testing.assert_allclose(c._frame_shift, 1000 * R[:, :2].T @ shift)
    assert c.swing_fallbacks == 1 and np.linalg.norm(swing.qd_contact) > 0
    assert c._charge >= c.config.compute.plan_s and ready == pytest.approx(c._charge)
    assert swing.t_start == pytest.approx(ready + c.config.command_lead_s)
    # a re-plan of that swing for a ball 3 mm lower is still met off the centre, not refused
    c.plan = swing
    lower = HitPrediction(pred.point - np.array([0.0, 0.0, 0.003]), 0.5, 1, True, None)
    again, _ = c._plan_swing(lower, np.zeros(2), lower.point - 0.02 * R[:, 2], kept, 0.0, 0.0)
    assert np.linalg.norm(c.reach_shift) > 0 and again.q_contact.shape == (6,)
    # far beyond the reach: the shifts run out, no slower swing of the same stroke is tried (it reaches no
    # farther), and the first error is raised
    c2 = _controller(pose)
    c2.stroke, c2._stroke_R, c2.move = stroke, R, object()
    far = HitPrediction(np.array([pred.point[0], -1.57, pred.point[2] + 0.1]), 0.5, 1, True, None)
    c2._charge = 0.0
    with pytest.raises(Unreachable):
        c2._plan_swing(far, np.zeros(2), far.point - 0.02 * R[:, 2], kept, 0.0, 0.0)
    assert c2._charge == pytest.approx(len(c2._shifts(far.point, R)) * c2.config.compute.plan_s)


def test_a_waiting_pose_out_of_reach_is_taken_off_the_centre_and_planned_after_its_attempts(pose):
    c = _controller(pose)
    stroke = np.array([15.0, 60.0, 0.0])
    pred = _out_of_reach(c, stroke, behind=c.config.backswing_m)
    pred = HitPrediction(pred.point, 1.0, 1, True, None)  # the swing is not due yet
    c.stroke = None  # the policy (the fixed stroke) chooses it
    ctx = ctl.StrokeContext(np.zeros((10, 3)), np.zeros((10, 3)), 0, np.asarray(READY_Q), "A", pred.point.copy(),
                            pred.time, 0.0)
    c._charge = 0.0
    assert c._maybe_plan(pred, np.zeros(2), 0.0, ctx)
    assert isinstance(c.move, ctl.Move) and c.plan is None
    R = c._stroke_R
    assert np.linalg.norm(c.reach_shift) > 0 and abs(c.reach_shift @ R[:, 2]) < 1e-9
    np.testing.assert_allclose(c.aim, pred.point)  # the aim stays the ball's
    # the move starts after every attempt it took, not before the shifted ones
    ready, decided = c._decisions[-1]
    assert decided is c.move and c._charge >= 2 * c.config.compute.plan_s
    assert ready == pytest.approx(c._charge) and c.move.t_start == pytest.approx(ready + c.config.command_lead_s)
    # its pose puts the face centre the shift off the aim, backswing_m behind it
    q_back = c.move.q_target
    want = pred.point - 0.02 * R[:, 2] + c.reach_shift - c.config.backswing_m * R[:, 2]
    np.testing.assert_allclose(fk_paddle(q_back, c.config.strike.mount)[:3, 3], want, atol=1e-6)


def test_the_swing_starts_early_when_waiting_a_frame_would_leave_the_arm_too_little_time(pose):
    cfg = ControllerConfig()
    stroke = np.array([15.0, 60.0, 0.0])
    aim = np.array([0.0, -1.57, 0.25])
    left = cfg.swing_s + cfg.early_swing_s / 2  # inside the early window, before swing_s
    t_hit = 1.0
    now = t_hit - cfg.command_lead_s - left
    pred = HitPrediction(aim.copy(), t_hit, 1, True, None)

    def waiting(q_from: np.ndarray, t_move: float) -> Controller:
        c = _controller(pose)
        c.stroke, c._stroke_R = stroke, ctl.stroke_orientation(stroke, c.config.strike.mount)
        q_back = ctl.backswing_pose(aim - 0.02 * c._stroke_R[:, 2], stroke, cfg.backswing_m, cfg.strike)
        c.move = ctl.plan_move(q_back, t_now=t_move, q_now=q_from, config=cfg.strike)
        c._decisions.append((t_move - cfg.command_lead_s, c.move))
        c.aim, c._aim_point, c.aim_time = aim.copy(), aim.copy(), t_hit
        c._charge = 0.0
        return c

    # at rest at the backswing pose: the swing waits for swing_s
    rested = waiting(np.asarray(READY_Q), now - 1.0)
    assert not rested._swing_due(pred, now)
    assert rested._charge == pytest.approx(cfg.compute.plan_s)  # the check is charged as a plan
    # still on a long move to the waiting pose (a late re-aim from far away): the swing starts now
    far_q = np.asarray(READY_Q) + np.radians([40.0, 10.0, -10.0, 30.0, 20.0, 40.0])
    busy = waiting(far_q, now - 0.02)
    assert busy._swing_due(pred, now)
    # outside the window nothing is checked, and early_swing_s 0 switches the check off
    assert not busy._swing_due(HitPrediction(aim, t_hit + 0.2, 1, True, None), now)
    off = _controller(pose, early_swing_s=0.0)
    off.stroke, off._stroke_R, off.move = busy.stroke, busy._stroke_R, busy.move
    off._decisions, off.aim, off._aim_point = list(busy._decisions), aim.copy(), aim.copy()
    assert not off._swing_due(pred, now)
    assert busy._swing_due(HitPrediction(aim, now + cfg.command_lead_s + cfg.swing_s - 0.01, 1, True, None), now)


def test_late_corrections_are_on_by_default_for_the_physics_predictor_only(pose):
    assert _controller(pose, predictor="physics").late_correction
    assert not _controller(pose, predictor="system1").late_correction
    assert _controller(pose, predictor="system1", late_correction=True).late_correction
    assert not _controller(pose, predictor="physics", late_correction=False).late_correction
