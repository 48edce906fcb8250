"""Under System 1, a stroke policy that reads an EKF's states has that EKF run beside the EMA; with
`ControllerConfig.side_timing` the plans meet the ball at the time the physics predictor gives from it for
the ball to reach the aim, while System 1 and System 2 still place the paddle."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.control.kinematics import RobotMount
from spikepingpong.control.strike import DEFAULT_STROKE_DEG, READY_Q, stroke_orientation
from spikepingpong.perception.system1 import HitPrediction
from spikepingpong.runtime.controller import Controller, ControllerConfig
from spikepingpong.runtime.session import SessionConfig, run_session
from spikepingpong.sim.camera import RgbdCamera, calibrated_camera


class EkfStroke:
    """The default stroke, from a policy that says it reads an EKF's states."""

    context_filter = "EKF"

    def __call__(self, ctx):
        return np.array(DEFAULT_STROKE_DEG, float)


@pytest.fixture(scope="module")
def pose():
    intr, T, _ = calibrated_camera(RgbdCamera())
    return intr, T


def _fed(pose, **kw) -> Controller:
    """A controller under System 1 with the EKF stroke, its side EKF fed a straight incoming flight."""
    c = Controller(*pose, ControllerConfig(predictor="system1", **kw), stroke_policy=EkfStroke())
    c.reset(READY_Q, "A", np.random.default_rng(0))
    assert c._side is not None
    p0, v = np.array([0.0, 0.6, 0.3]), np.array([0.0, -6.0, 0.0])
    for k in range(6):
        t = k / 60
        c._side.update(t, p0 + v * t + np.array([0.0, 0.0, -0.5 * 9.81 * t * t]))
    return c


def test_the_side_time_is_when_its_ball_reaches_the_aim(pose):
    c = _fed(pose)
    crossing = c._side_crossing()
    assert crossing is not None
    t, p, v = crossing
    assert p[1] == pytest.approx(C.HITTING_PLANE_Y, abs=1e-6) and v[1] < 0  # (located inside its step)
    pred = HitPrediction(p + np.array([0.01, 0.0, 0.0]), t - 0.004, 0, True)
    assert c._side_dt(crossing, pred) == pytest.approx(0.004, abs=1e-12)
    # an aim 2 cm along the face's normal off the crossing: the ball's straight path reaches it later or sooner
    n = c._stroke_R[:, 2]
    aim = p + 0.02 * n
    expected = t + float(n @ (aim - p)) / float(n @ v) - pred.time
    assert c._side_dt(crossing, pred, aim) == pytest.approx(expected, abs=1e-12)
    assert abs(expected - 0.004) > 1e-3  # the face's tilt matters: not the plane's time
    # an answer further off than System 2 may move the time is not used
    far = HitPrediction(p, t - 0.4, 0, True)
    assert c._side_dt(crossing, far) is None


def test_no_side_time_where_it_is_off_or_no_ekf_runs(pose):
    assert _fed(pose, side_timing=False)._side_crossing() is None
    plain = Controller(*pose, ControllerConfig(predictor="system1"))  # the fixed stroke reads the EMA: no side EKF
    plain.reset(READY_Q, "A", np.random.default_rng(0))
    assert plain._side is None and plain._side_crossing() is None
    c = _fed(pose)
    c._charge = 0.0
    c._side_crossing()
    assert c._charge == pytest.approx(c.config.compute.side_predict_s)  # its flight is charged


def _session(shots: int, seed: int, **controller):
    """The shipped EKF-state IMPACT under System 1 + System 2 on launcher shots (randomised physics)."""
    return run_session(SessionConfig(shots=shots, seed=seed, stroke="impact-hindsight-ekf", system2="shipped",
                                     camera="model", spike=False, measure_spikes=False,
                                     controller=ControllerConfig(predictor="system1", **controller)))


def _run(side_timing: bool, monkeypatch):
    crossings: dict[tuple[int, int], tuple] = {}
    real = Controller._side_crossing

    def spy(self):
        out = real(self)
        if out is not None:  # keyed by the shot's frame list and the frame being processed
            crossings[(id(self.frames), len(self.frames))] = out
        return out

    monkeypatch.setattr(Controller, "_side_crossing", spy)
    res = _session(16, 20710, side_timing=side_timing)
    rows = []  # per shot, on its last planning frame
    for s, r in zip(res.shots, res.summary["per_shot"], strict=True):
        if r["truth"]["crossing_time_s"] is None or not any(f.new_plan for f in s.run.frames):
            continue  # a ball that never crosses the plane, or a shot with no plan
        k = max(i for i, f in enumerate(s.run.frames) if f.new_plan)
        f = s.run.frames[k]
        crossing = crossings.get((id(s.run.frames), k))
        at_aim = np.nan  # the side EKF's time for its ball to reach the aim the shot ended with, on that face
        if crossing is not None:
            t, p, v = crossing
            n = stroke_orientation(s.run.stroke, RobotMount())[:, 2]
            at_aim = t + float(n @ (s.run.aim - p)) / float(n @ v)
        rows.append((s.run.aim_time - f.prediction.time,  # the time applied to System 1's
                     f.correction_dt_ms / 1000.0,  # System 2's own dt
                     f.prediction.time + f.correction_dt_ms / 1000.0 - r["truth"]["crossing_time_s"],
                     np.nan if crossing is None else crossing[0] - r["truth"]["crossing_time_s"],
                     at_aim - s.run.aim_time))
    return np.array(rows)


def test_the_side_ekf_times_the_crossing_better_and_the_plans_use_it(monkeypatch):
    """Closed loop: at the shots' last plans the side EKF's time for the ball to cross the hitting plane is
    nearer the truth (median) than System 1's moved by System 2's dt, and the plan meets the ball at the side EKF's
    time while System 2 is still asked and what it said recorded; without side timing the plan keeps System
    1 + System 2's time and no side flight is run."""
    off = _run(False, monkeypatch)
    assert len(off) >= 12
    assert np.all(np.isnan(off[:, 3]))  # off: never flown
    np.testing.assert_allclose(off[:, 0], off[:, 1], atol=1e-9)  # the plan's time is System 1's + System 2's dt
    on = _run(True, monkeypatch)
    assert np.all(np.isfinite(on[:, 3]))
    med = lambda e: float(np.median(np.abs(e)))  # noqa: E731  (a last plan made before the bounce is far off either way)
    assert med(on[:, 3]) < 0.5 * med(on[:, 2]) and med(on[:, 3]) < 0.0015
    assert np.all(on[:, 1] != 0.0)  # System 2 was asked ...
    assert np.max(np.abs(on[:, 0] - on[:, 1])) > 0.002  # ... and its dt is not the one the plan used:
    np.testing.assert_allclose(on[:, 4], 0.0, atol=1e-9)  # the plan meets the ball when the side EKF's reaches it


def test_late_corrections_timed_by_the_side_ekf_keep_the_aim(monkeypatch):
    """With late corrections on under side timing, a correction moves the swing under way to the side EKF's
    time for the aim it has: System 1's late point does not move the paddle."""
    seen = []
    real = Controller._correct_late

    def spy(self, pred, corr_mm, own_time, dt, now, aim=None):
        before = None if self.aim is None else self.aim.copy()
        charged = self._charge  # (the check's own flight is not the controller's)
        expected = self._side_dt(self._side_crossing(), replace(pred, time=own_time), before)
        self._charge = charged
        ok = real(self, pred, corr_mm, own_time, dt, now, aim=aim)
        seen.append((aim, before, self.aim.copy(), ok, pred.time, self.aim_time, own_time + expected))
        return ok

    monkeypatch.setattr(Controller, "_correct_late", spy)
    res = _session(6, 20713, late_correction=True)
    done = [s for s in seen if s[3]]
    assert done and sum(r.get("late_corrections", 0) or 0 for r in res.summary["per_shot"]) == len(done)
    for aim, before, after, _, t_pred, t_aim, t_side in done:
        assert aim is not None
        np.testing.assert_array_equal(aim, before)  # the aim in force ...
        np.testing.assert_array_equal(after, before)  # ... is kept
        assert t_aim == t_pred == pytest.approx(t_side, abs=1e-12)  # at the side EKF's time for it
