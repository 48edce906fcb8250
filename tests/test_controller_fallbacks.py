"""The controller's two ways of not leaving a reachable ball to a paddle at rest: a crossing just outside
the workspace is met at its edge, and a first swing that cannot reach its speed in time is planned with
the stroke the waiting pose was planned for, or slower."""

from __future__ import annotations

import numpy as np
import pytest

import spikepingpong.runtime.controller as ctl
from spikepingpong.control.strike import READY_Q, StrikeInfeasible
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
