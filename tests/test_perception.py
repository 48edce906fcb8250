"""Filters and hitting-plane predictors (System 1 and the physics predictor)."""

from __future__ import annotations

import ast
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.perception import BallEkf, EkfConfig, EmaFilter, Flight, evaluate_flight, system1_predict
from spikepingpong.physics import DEFAULT, PAPER_SYSTEM1, BallState, EventKind, simulate

G = C.GRAVITY


def test_system1_direct_case_is_the_parabola():
    p, v = np.array([0.1, -0.6, 0.30]), np.array([0.2, -4.0, 1.0])
    pred = system1_predict(p, v, 2.0)
    t = (C.HITTING_PLANE_Y - p[1]) / v[1]
    assert pred.rebounds == 0 and pred.time == pytest.approx(2.0 + t)
    np.testing.assert_allclose(pred.point, [p[0] + v[0] * t, C.HITTING_PLANE_Y, p[2] + v[2] * t - 0.5 * G * t * t])


def test_system1_rebound_matches_the_paper_model_flight():
    state = BallState([[0.05, 1.5, 0.3]], [[-0.1, -6.0, 1.0]], [[0.0, 0.0, 0.0]])
    r = simulate(state, PAPER_SYSTEM1, 1.5, stop_y=C.HITTING_PLANE_Y)
    has, t, p = r.events.first(EventKind.PLANE, 1)
    pred = system1_predict(state.p[0], state.v[0], 0.0, restitution=PAPER_SYSTEM1.table_restitution)
    assert pred.rebounds == 1
    np.testing.assert_allclose(pred.point, p[0], atol=1e-6)  # Algorithm 1 is the drag-free model exactly
    assert pred.time == pytest.approx(t[0], abs=1e-6)


def test_system1_unhittable_and_receding():
    far = system1_predict(np.array([0.7, -1.0, 0.2]), np.array([1.0, -4.0, 0.5]), 0.0)
    assert not far.hittable and far.reason == "outside the workspace"
    away = system1_predict(np.array([0.0, -1.0, 0.2]), np.array([0.0, 4.0, 0.5]), 0.0)
    assert not away.hittable and np.isnan(away.point).all()


def test_ema_rules_for_bad_input():
    f = EmaFilter()
    s = f.update(0.0, np.array([0.0, 1.0, 0.3]))
    assert s is not None
    assert f.update(-0.1, np.array([5.0, 5.0, 5.0])) is s  # a frame from the past is ignored
    assert f.update(0.02, np.array([np.nan, 0.0, 0.0])) is s  # NaN depth: ignored
    f.update(0.02, np.array([0.0, 0.9, 0.3]))
    fresh = f.update(2.0, np.array([1.0, 1.0, 0.2]))  # a gap of more than 1 s resets
    np.testing.assert_array_equal(fresh.p, [1.0, 1.0, 0.2])
    np.testing.assert_array_equal(fresh.v, 0.0)


def test_ema_converges_on_a_clean_drag_free_flight():
    state = BallState([[0.1, 1.6, 0.35]], [[-0.2, -6.5, 0.8]], [[0.0, 0.0, 0.0]])
    r = simulate(state, PAPER_SYSTEM1, 0.35, record_every=1)
    f = EmaFilter()
    for k in range(0, 340, 17):
        s = f.update(r.times[k], r.positions[k, 0])
    np.testing.assert_allclose(s.v, r.velocities[k, 0], atol=0.02)


def _sim_flight(seed, noise=0.004, params=None):
    rng = np.random.default_rng(seed)
    state = BallState([[rng.uniform(-0.2, 0.2), 1.6, 0.35]], [[rng.uniform(-0.5, 0.5), -6.5, 1.3]],
                      [[rng.choice([-1, 1]) * 60.0, 0.0, 0.0]])
    r = simulate(state, DEFAULT if params is None else params, 1.5, record_every=1, stop_y=C.HITTING_PLANE_Y)
    has, tc, pc = r.events.first(EventKind.PLANE, 1)
    ts = np.arange(0.0, tc[0], 1 / 60)
    idx = np.round(ts / 1e-3).astype(int)
    return Flight("sim", ts, r.positions[idx, 0] + rng.normal(0, noise, (len(ts), 3)), pc[0], tc[0],
                  C.HITTING_PLANE_Y)


def test_physics_predictor_beats_system1_on_spinning_shots():
    """Scored on a world with randomised physics (each flight its own draw), not on the model the
    predictor assumes (it uses DEFAULT)."""
    from spikepingpong.physics import RandomisationRanges

    errs = {"system1": [], "physics": []}
    for seed in range(8):
        world = RandomisationRanges().sample(np.random.default_rng(100 + seed))
        res = evaluate_flight(_sim_flight(seed, params=world), DEFAULT, 0.004)["100ms"]
        for k in errs:
            errs[k].append(res[k][0])
    assert np.median(errs["physics"]) < 20.0
    assert np.median(errs["physics"]) * 1.5 < np.median(errs["system1"])


def test_ekf_gates_an_outlier():
    f = _sim_flight(0, noise=0.002)
    ekf = BallEkf(EkfConfig(meas_sigma=0.002))
    for k in range(10):
        ekf.update(f.t[k], f.z[k])
    before = ekf.state.p.copy()
    ekf.update(f.t[10], f.z[10] + np.array([0.0, 0.0, 0.3]))  # a detection 30 cm off
    assert ekf.rejected == 1
    assert np.linalg.norm(ekf.state.p - before) < 0.2
    ekf.update(f.t[11], f.z[11])
    assert np.linalg.norm(ekf.state.p - f.z[11]) < 0.02


def test_perception_never_imports_sim():
    root = Path(__file__).resolve().parents[1] / "src" / "spikepingpong" / "perception"
    for path in root.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.startswith(("spikepingpong.sim", "spikepingpong.bench", "spikepingpong.training"))
                           for n in names), f"{path.name} imports the simulator's side"


def test_physics_predictor_reports_its_uncertainty():
    from spikepingpong.perception import physics_predict

    f = _sim_flight(1, noise=0.003)
    ekf = BallEkf(EkfConfig(meas_sigma=0.003))
    for k in range(12):
        ekf.update(f.t[k], f.z[k])
    pred, spread, t_std = physics_predict(ekf.t, ekf.x, ekf.P, DEFAULT, samples=64)
    assert pred.hittable or np.all(np.isfinite(pred.point))
    assert np.all(np.isfinite(spread[[0, 2]])) and 0 < spread[0] < 0.2 and 0 < t_std < 0.1
    assert np.hypot(*(pred.point - f.cross_point)[[0, 2]]) < 5 * max(spread[0], spread[2]) + 0.01


def test_the_ekf_believes_the_bounce_it_measures_over_the_table_it_assumes():
    """A table whose friction and restitution are not the model's: with the table's uncertainty added at
    the bounce (EkfConfig.bounce_sigma) the crossing time is right within a few frames of the bounce;
    taking the model's table as exact, the filter keeps its wrong idea of the bounce for longer."""
    from spikepingpong.perception import physics_predict
    from spikepingpong.physics import BallState, EventKind, simulate

    errs = {"exact": [], "uncertain": []}
    for seed in range(10):
        rng = np.random.default_rng(seed)
        world = replace(DEFAULT, table_friction=DEFAULT.table_friction + rng.choice([-1, 1]) * 0.06,
                        table_restitution=DEFAULT.table_restitution + rng.uniform(-0.025, 0.025))
        start = BallState([[rng.uniform(-0.2, 0.2), 1.6, 0.35]], [[rng.uniform(-0.4, 0.4), -6.0, 1.0]],
                          [[rng.uniform(-80, 80), 0.0, 0.0]])
        r = simulate(start, world, 1.5, record_every=1, stop_y=C.HITTING_PLANE_Y)
        has, tc, _ = r.events.first(EventKind.PLANE, 1)
        t_bounce = r.events.t[r.events.kind == EventKind.TABLE]
        if not has[0] or len(t_bounce) != 1:
            continue
        ts = np.arange(0.0, tc[0], 1 / 60)
        z = r.positions[np.round(ts / 1e-3).astype(int), 0] + rng.normal(0, 0.002, (len(ts), 3))
        for name, sigma in (("exact", (0.0, 0.0)), ("uncertain", None)):
            ekf = BallEkf(EkfConfig(meas_sigma=0.002) if sigma is None else EkfConfig(meas_sigma=0.002,
                                                                                        bounce_sigma=sigma))
            after = []
            for k in range(len(ts)):
                ekf.update(ts[k], z[k])
                if ts[k] > t_bounce[0] and len(after) < 3:
                    pred, _, _ = physics_predict(ekf.t, ekf.x, None, DEFAULT, samples=1)
                    after.append(abs(pred.time - tc[0]))
            errs[name].append(after[1:])  # the second and third frames after the bounce
    exact, uncertain = (np.median(np.array(errs[k]), axis=0) for k in ("exact", "uncertain"))
    assert len(errs["exact"]) >= 6
    assert np.all(uncertain < 0.5 * exact), (exact, uncertain)
    assert uncertain[1] < 0.005  # s, three frames after the bounce


def test_ekf_config_refuses_a_bad_bounce_sigma():
    with pytest.raises(ValueError, match="bounce_sigma"):
        EkfConfig(bounce_sigma=(-0.01, 0.04))
    with pytest.raises(ValueError, match="bounce_sigma"):
        EkfConfig(bounce_sigma=(float("nan"), 0.04))
    for bad in (0.02, (0.01, 0.02, 0.03), ("a", 0.04), ((0.01,), 0.04), None):  # once a TypeError, or accepted
        with pytest.raises(ValueError, match="bounce_sigma"):
            EkfConfig(bounce_sigma=bad)
    assert EkfConfig(bounce_sigma=(0, 0)).bounce_sigma == (0, 0)  # the exact table
