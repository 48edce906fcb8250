"""IMPACT: the three forward passes agree, checkpoints round-trip with their normalisers and refuse a
mismatch, the adjustment means the same in collection and deployment (a demonstration's own stroke
reproduces its own joint command), and training on a tiny dataset beats the fixed stroke on its shots."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.perception.ema import HISTORY
from spikepingpong.perception.impact import CENTRE, ImpactConfig, ImpactModel, ImpactPolicy, features, forward
from spikepingpong.runtime.controller import ControllerConfig
from spikepingpong.runtime.session import SessionConfig, make_recorder, run_session
from spikepingpong.training.impact import Demos, build_net, extract, fit_and_save, save, train

TINY = ImpactConfig(d_model=16, heads=2, layers=1, ff=16, hidden=16, dropout=0.0)


def _demos(n=80, seed=0) -> Demos:
    """Synthetic demonstrations whose stroke is a smooth function of the ball and the region."""
    rng = np.random.default_rng(seed)
    k = HISTORY
    p0 = np.c_[rng.uniform(-0.3, 0.3, n), rng.uniform(-0.6, -0.2, n), rng.uniform(0.1, 0.4, n)]
    v = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-6, -4, n), rng.uniform(-1, 1, n)]
    t = np.arange(k) / 60.0
    pos = p0[:, None] + v[:, None] * t[None, :, None]
    vel = np.repeat(v[:, None], k, axis=1)
    mask = np.ones((n, k), bool)
    mask[: n // 4, :3] = False
    target = np.array([C.TARGET_NAMES[i % 4] for i in range(n)])
    side = np.where(np.isin(target, ["A", "C"]), -1.0, 1.0)
    label = np.c_[2 * p0[:, 2], 3 * v[:, 2], 10 * side + 5 * p0[:, 0]]
    keys = np.c_[np.zeros(n, int), np.arange(n)]
    split = np.array(["train" if i % 5 else "val" for i in range(n)])
    # where each return landed: in its region's quarter, the twist (third label) moving it across
    landing = np.array([C.TARGETS[t] for t in target]) + np.c_[0.01 * (label[:, 2] - 10 * side),
                                                               rng.uniform(-0.3, 0.3, n)]
    return Demos(pos, vel, mask, np.zeros((n, 6)) + rng.normal(0, 0.01, (n, 6)), target, label, keys, split, landing)


@pytest.mark.parametrize("variant", ["onehot", "per-region", "landing"])
def test_torch_numpy_and_compiled_passes_agree_and_the_checkpoint_round_trips(tmp_path, variant):
    import torch

    cfg = ImpactConfig(**{**TINY.__dict__, "variant": variant})
    d = _demos()
    weights, _ = train(d, cfg, epochs=2, batch=8, seed=0)
    path = tmp_path / "impact.npz"
    save(path, weights, cfg, {"note": "test"})
    model = ImpactModel(path)
    assert model.config == cfg and model.card == {"note": "test"}
    goal = list(d.landing) if variant == "landing" else d.target
    pred = model.predict(d.positions, d.velocities, d.mask, d.q, goal)
    one = np.array([model.predict_one(d.positions[i], d.velocities[i], d.mask[i], d.q[i], goal[i])
                    for i in range(len(d))])
    np.testing.assert_allclose(one, pred, atol=1e-9)
    for pre in cfg.prefixes:  # the torch module with the same weights gives the same answer
        net = build_net(cfg)
        state = {k[len(pre):]: torch.as_tensor(v) for k, v in weights.items()
                 if k.startswith(pre) and not k[len(pre):].startswith("norm.")}
        net.load_state_dict(state)
        net.double().eval()
        sel = d.target == pre[:-1] if pre else np.ones(len(d), bool)
        norm = {k: weights[f"{pre}norm.{k}"] for k in ("p_min", "p_span", "v_mean", "v_std", "q_mean", "q_std")}
        xs = features(d.positions[sel], d.velocities[sel], d.mask[sel], d.q[sel],
                      d.landing[sel] if variant == "landing" else d.target[sel], norm, variant)
        with torch.no_grad():
            y_t = net(*(torch.as_tensor(a, dtype=torch.float64) for a in xs)).numpy()
        net_w = {k[len(pre):]: v for k, v in weights.items() if k.startswith(pre)}
        np.testing.assert_allclose(forward(net_w, cfg, *xs), y_t, atol=1e-5)


def test_training_lowers_the_validation_loss_and_learns_the_region():
    d = _demos(160)
    _, hist = train(d, TINY, epochs=80, batch=8, seed=0)
    h = hist["all"]
    assert min(h["val_loss"]) < 0.1 * h["val_loss"][0]
    assert h["val_mae_deg"][h["best_epoch"]] < 0.25 * np.abs(d.part("val").label - d.part("train").label.mean(0)).mean()


def test_the_landing_variant_learns_the_stroke_for_a_point_and_aims_a_region_at_its_centre(tmp_path):
    """Trained on where each return landed, the model answers the stroke that sends this ball to a point:
    here the twist is a known function of the landing's x (and the ball), which the region alone cannot
    give (the one-hot model learns the region's mean); a region is aimed at its centre; demonstrations
    with no measured landing are left out; a non-finite point is refused."""
    d = _demos(240, seed=3)
    d.landing[:, 0] = [C.TARGETS[t][0] for t in d.target] + np.random.default_rng(4).uniform(-0.3, 0.3, len(d))
    d.label[:, 2] = 60.0 * d.landing[:, 0] + 5 * d.positions[:, -1, 0]  # the twist that reaches x from this ball
    cfg = ImpactConfig(**{**TINY.__dict__, "variant": "landing"})
    weights, _ = train(d, cfg, epochs=60, batch=8, seed=0)
    path = tmp_path / "landing.npz"
    save(path, weights, cfg, {})
    model = ImpactModel(path)
    va = d.part("val")
    got = model.predict(va.positions, va.velocities, va.mask, va.q, list(va.landing))[:, 2]
    err_mean = np.abs(va.label[:, 2] - d.part("train").label[:, 2].mean()).mean()
    assert np.abs(got - va.label[:, 2]).mean() < 0.2 * err_mean
    onehot, _ = train(d, TINY, epochs=60, batch=8, seed=0)  # the paper's label: the region it landed in
    save(tmp_path / "onehot.npz", onehot, TINY, {})
    by_region = ImpactModel(tmp_path / "onehot.npz").predict(va.positions, va.velocities, va.mask, va.q, va.target)
    assert np.abs(got - va.label[:, 2]).mean() < 0.5 * np.abs(by_region[:, 2] - va.label[:, 2]).mean()
    i = 0
    for t in C.TARGET_NAMES:  # a region stands for its centre
        np.testing.assert_allclose(model.predict_one(va.positions[i], va.velocities[i], va.mask[i], va.q[i], t),
                                   model.predict_one(va.positions[i], va.velocities[i], va.mask[i], va.q[i],
                                                     np.array(C.TARGETS[t])), atol=1e-12)
    with pytest.raises(ValueError, match="finite point"):
        model.predict_one(va.positions[i], va.velocities[i], va.mask[i], va.q[i], np.array([np.nan, 1.0]))
    # a demonstration whose return never landed (NaN) is no example of reaching a point: left out, not a NaN loss
    few = d.select(np.arange(len(d)) < 40)
    few.landing[::2] = np.nan
    w2, h2 = train(few, cfg, epochs=2, batch=8, seed=0)
    assert all(np.isfinite(v).all() for v in w2.values()) and np.isfinite(h2["all"]["val_loss"]).all()


def test_fine_tuning_starts_from_the_model_and_keeps_its_normalisers(tmp_path):
    d = _demos(160)
    weights, _ = train(d, TINY, epochs=20, batch=8, seed=0)
    base_path = tmp_path / "base.npz"
    save(base_path, weights, TINY, {})
    base = ImpactModel(base_path)
    few = d.select(np.arange(len(d)) < 40)  # another, smaller set: its own normaliser would differ
    still, _ = train(few, TINY, epochs=1, batch=8, lr=0.0, seed=1, init=base)  # no step: the start comes back
    for k, v in weights.items():
        np.testing.assert_allclose(still[k], v, atol=1e-6, err_msg=k)
    tuned, hist = train(few, TINY, epochs=10, batch=4, lr=3e-4, seed=1, init=base)
    assert all(np.array_equal(tuned[f"norm.{k}"], weights[f"norm.{k}"]) for k in ("p_min", "v_std", "y_mean"))
    assert not np.array_equal(tuned["head.3.weight"], weights["head.3.weight"])
    scratch, hist0 = train(few, TINY, epochs=10, batch=4, lr=3e-4, seed=1)
    assert not np.array_equal(scratch["norm.y_mean"], weights["norm.y_mean"])
    # starting from the trained model, the few demonstrations are fitted better than from scratch
    assert hist["all"]["val_mae_deg"][0] < hist0["all"]["val_mae_deg"][0]  # in degrees: the two scale differently


def test_a_checkpoint_without_its_normaliser_or_with_nan_is_refused_and_the_policy_checks_the_filter(tmp_path):
    d = _demos()
    weights, _ = train(d, TINY, epochs=1, batch=8, seed=0)
    bad = tmp_path / "no_norm.npz"
    save(bad, {k: v for k, v in weights.items() if not k.startswith("norm.")}, TINY, {})
    with pytest.raises(ValueError, match="normaliser"):
        ImpactModel(bad)
    nan = tmp_path / "nan.npz"
    save(nan, {k: v * np.nan if k == "head.3.bias" else v for k, v in weights.items()}, TINY, {})
    with pytest.raises(ValueError, match="non-finite"):
        ImpactModel(nan)
    ok = tmp_path / "ok.npz"
    save(ok, weights, TINY, {})
    with pytest.raises(ValueError, match="EKF"):
        ImpactPolicy(ok, predictor="physics")  # trained on System 1's EMA states
    assert ImpactPolicy(ok, predictor="rnn").model.config.predictor == "system1"  # the RNN reads EMA states too
    ekf = tmp_path / "ekf.npz"  # trained on the physics predictor's EKF states: System 1 runs an EKF beside its EMA
    save(ekf, weights, replace(TINY, predictor="physics"), {})
    assert ImpactPolicy(ekf, predictor="system1").context_filter == "EKF"
    assert ImpactPolicy(ekf, predictor="physics").context_filter == "EKF"
    with pytest.raises(ValueError, match="target"):
        ImpactModel(ok).predict_one(d.positions[0], d.velocities[0], d.mask[0], d.q[0], "E")


@pytest.fixture(scope="module")
def random_demos(tmp_path_factory):
    """A tiny dataset the way `collect --stroke random` records it."""
    root = tmp_path_factory.mktemp("impact") / "ds"
    cfg = SessionConfig(shots=10, seed=4242, stroke="random", spike=False, measure_spikes=False,
                        controller=ControllerConfig(predictor="physics"))
    rec = make_recorder(root, cfg.scenario, cfg.seed, "physics", "none", "random")
    return root, run_session(cfg, recorder=rec)


def test_a_demonstrations_own_stroke_reproduces_its_own_joint_command(random_demos, tmp_path):
    """The adjustment means the same in collection and deployment: a model that answers a demonstration's
    own adjustment, fed through the policy's input path (normalisers, de-normalisation, centre + it), makes
    the controller strike the demonstration's stroke with its joint commands."""
    root, session = random_demos
    demos, info = extract(root)
    assert info["teacher"] == "random" and len(demos)
    key = tuple(demos.keys[0])
    shot = next(s for s in session.shots if s.index == key[1])
    adj = demos.label[0]
    np.testing.assert_allclose(CENTRE + adj, shot.run.stroke, atol=1e-9)
    # a checkpoint whose head answers exactly this adjustment (the rest of the net and the normalisers as
    # trained on something else: the input path is exercised, the answer is fixed)
    cfg = ImpactConfig(**{**TINY.__dict__, "predictor": "physics"})
    weights, _ = train(_demos(), cfg, epochs=1, batch=8, seed=0)
    weights["head.3.weight"] = np.zeros_like(weights["head.3.weight"])
    weights["head.3.bias"] = (adj - weights["norm.y_mean"]) / weights["norm.y_std"]
    path = tmp_path / "oracle.npz"
    save(path, weights, cfg, {})
    redo = run_session(SessionConfig(shots=1, first=key[1], seed=key[0], stroke=str(path), spike=False,
                                     measure_spikes=False, controller=ControllerConfig(predictor="physics")))
    again = redo.shots[0]
    np.testing.assert_allclose(again.run.stroke, shot.run.stroke, atol=1e-9)  # the same stroke, the same sign
    c0, c1 = shot.run.world.contact, again.run.world.contact
    assert c0 is not None and c1 is not None
    # the joint command at the contact: the same pose (a sign error would be degrees away)
    i0 = int(np.searchsorted(shot.run.cycles.t, c0.t))
    i1 = int(np.searchsorted(again.run.cycles.t, c1.t))
    np.testing.assert_allclose(np.asarray(again.run.cycles.cmd_q[i1]), np.asarray(shot.run.cycles.cmd_q[i0]),
                               atol=2e-3)
    assert abs(c1.t - c0.t) < 2e-3


def test_impact_trained_on_the_planners_strokes_beats_the_fixed_stroke_on_its_own_shots(tmp_path):
    root = tmp_path / "teacher"
    cfg = SessionConfig(shots=16, seed=4343, stroke="planner", spike=False, measure_spikes=False,
                        controller=ControllerConfig(predictor="physics"))
    run_session(cfg, recorder=make_recorder(root, cfg.scenario, cfg.seed, "physics", "none", "planner"))
    out = tmp_path / "impact.npz"
    res = fit_and_save(root, out, epochs=200, batch=4, seed=0,
                       cfg=ImpactConfig(d_model=32, heads=4, layers=1, ff=32, hidden=32, dropout=0.0))
    assert res["card"]["teacher"] == "planner"
    assert (root / "meta" / "impact_split.json").is_file() and out.with_suffix(".card.json").is_file()

    def success(stroke: str) -> float:
        r = run_session(SessionConfig(**{**cfg.__dict__, "stroke": stroke}))
        return r.summary["success_30cm"]

    fixed, learned = success("fixed"), success(str(out))
    assert learned >= fixed + 0.25, (learned, fixed)


def test_hindsight_relabels_each_demonstration_for_every_region_by_its_measured_landing(random_demos, tmp_path):
    """A relabelled stroke, flown through our physics from the demonstration's own context, lands where the
    demonstration's stroke lands in the model moved by (region's centre - measured landing): the model's
    error for that ball taken as measured. The labels carry the swing speed; a planner teacher's
    demonstrations are refused."""
    from spikepingpong.control.planner import StrokePlanner
    from spikepingpong.perception.impact import SPEED_CENTRE
    from spikepingpong.training.impact import hindsight

    root, _ = random_demos
    demos, _ = extract(root)
    relabelled, info = hindsight(demos)
    assert len(relabelled) == info["relabelled"] > 0 and relabelled.label.shape[1] == 4
    assert sum(info["dropped_pairs"].values()) + len(relabelled) == 4 * len(demos)
    planner = StrokePlanner()
    for r in range(len(relabelled)):
        i = next(j for j in range(len(demos)) if tuple(demos.keys[j]) == tuple(relabelled.keys[r]))
        assert relabelled.split[r] == demos.split[i]  # a demonstration's labels stay in its part
        planner.reset()
        m = demos.mask[i]
        ball = planner.incoming(demos.positions[i][m], demos.velocities[i][m], int(m.sum()), demos.hit[i])
        own = planner.landing(np.r_[CENTRE + demos.label[i], demos.speed[i]][None], ball)["xy"][0]
        new = planner.landing(np.r_[CENTRE + relabelled.label[r, :3], SPEED_CENTRE + relabelled.label[r, 3]][None],
                              ball)["xy"][0]
        goal = np.asarray(C.TARGETS[relabelled.target[r]])
        np.testing.assert_allclose(new, own + goal - demos.landing[i], atol=0.02)
        np.testing.assert_allclose(relabelled.landing[r], goal)
    # a stroke struck slower than the default would have landed elsewhere in the model: other labels
    slower, _ = hindsight(replace(demos, speed=np.full(len(demos), 0.8)))

    def by_pair(d):
        return {(*map(int, d.keys[r]), d.target[r]): d.label[r] for r in range(len(d))}

    a, b = by_pair(relabelled), by_pair(slower)
    common = set(a) & set(b)
    assert common and max(np.abs(a[k] - b[k]).max() for k in common) > 0.5
    res = fit_and_save(root, tmp_path / "hs.npz", epochs=2, batch=8, relabel="hindsight", cfg=TINY)
    assert res["card"]["relabel"]["relabelled"] == len(relabelled)
    policy = ImpactPolicy(tmp_path / "hs.npz", predictor="physics")
    assert policy.model.config.speed
    # a strided model's inputs are its rows 3 states apart; its labels are relabelled from the last K states,
    # the same labels as a stride of 1 gives
    wide, _ = extract(root, stride=3)
    assert len(wide) == len(demos) and not np.allclose(wide.positions, demos.positions)
    res3 = fit_and_save(root, tmp_path / "hs3.npz", epochs=2, batch=8, relabel="hindsight", cfg=TINY, stride=3)
    assert res3["card"]["relabel"] == res["card"]["relabel"] and ImpactModel(tmp_path / "hs3.npz").config.stride == 3
    assert "3 accepted state(s) apart" in res3["card"]["context"]
    # on the EKF's states run again on the measurements: the checkpoint says so, and its policy reads them
    rese = fit_and_save(root, tmp_path / "hse.npz", epochs=2, batch=8, relabel="hindsight", cfg=TINY, context="ekf")
    assert ImpactModel(tmp_path / "hse.npz").config.context_filter == "EKF" and "EKF" in rese["card"]["context"]
    assert ImpactPolicy(tmp_path / "hse.npz", predictor="system1").context_filter == "EKF"
    with pytest.raises(ValueError, match="context"):
        fit_and_save(root, tmp_path / "bad.npz", epochs=1, context="kalman")
    with pytest.raises(ValueError, match="random demonstrations"):
        hindsight(replace(demos, label=np.c_[demos.label, np.zeros(len(demos))]))  # four columns: a planner's


@pytest.mark.parametrize("name,key,context_filter", [("impact-hindsight", "hindsight", ""),
                                                      ("impact-hindsight-ekf", "hindsight-ekf", "EKF")])
def test_the_shipped_hindsight_models_say_how_they_were_made_and_the_ekf_one_is_the_default_with_system1(
        name, key, context_filter):
    """`demo` with System 1 strikes with the shipped IMPACT relabelled in hindsight on an EKF's states: a
    System 1 model with the swing speed, whose card records its relabelling, its contexts, its seeds and a
    test part it beats the mean stroke on; the same on the EMA's states ships beside it."""
    import argparse
    import json

    from spikepingpong.cli import _policy
    from spikepingpong.perception.impact import SHIPPED, load_policy

    assert _policy(argparse.Namespace(policy=None, predictor="system1", system2="shipped")) == "impact-hindsight-ekf"
    assert _policy(argparse.Namespace(policy=None, predictor="physics", system2="shipped")) == "impact-planner"
    policy = load_policy(name, "system1")
    assert policy.model.path == SHIPPED[key] and policy.context_filter == (context_filter or "EMA")
    cfg, card = policy.model.config, policy.model.card
    assert cfg.speed and cfg.variant == "onehot" and cfg.predictor == "system1" and cfg.teacher == "random"
    assert cfg.context_filter == context_filter and cfg.stride == 1
    assert card["relabel"]["method"] == "hindsight" and card["relabel"]["relabelled"] > 4 * 1000
    test = card["figures"]["test"]
    assert all(a < b for a, b in zip(test["mae_deg"], test["mae_deg_mean_stroke"], strict=True))
    assert card["session_seeds"] == [4000, 4001, 4002, 4003]
    assert json.loads(SHIPPED[key].with_suffix(".card.json").read_text()) == card  # the card beside it


def test_context_rows_space_the_rows_apart_and_end_at_the_newest():
    from spikepingpong.perception.ema import context_rows

    np.testing.assert_array_equal(context_rows(40, 10, 1), np.arange(30, 40))
    np.testing.assert_array_equal(context_rows(40, 10, 3), np.arange(12, 40, 3))
    np.testing.assert_array_equal(context_rows(25, 10, 3), np.arange(0, 25, 3))  # fewer than K: the real rows
    np.testing.assert_array_equal(context_rows(0, 10, 3), np.zeros(0, int))
    with pytest.raises(ValueError):
        context_rows(10, 10, 0)
    with pytest.raises(ValueError, match="stride"):
        ImpactConfig(stride=99)


@pytest.mark.parametrize("stride,context_filter", [(3, ""), (1, "EKF"), (2, "EKF")])
def test_a_context_is_the_same_in_deployment_as_training_reads_it(tmp_path, monkeypatch, stride, context_filter):
    """Every context the controller fed IMPACT under System 1 is the one training extracts from the recorded
    dataset at that frame: rows `stride` states apart (one rule, perception.ema.context_rows, both ways),
    and for a model trained on the EKF's states the EKF the controller runs beside its EMA, the one
    training runs again on the recorded measurements (`ekf_replay`), spin included."""
    from spikepingpong.data.dataset import EpisodeDataset
    from spikepingpong.training.impact import ekf_replay
    from spikepingpong.training.system2 import context_at

    cfg = ImpactConfig(**{**TINY.__dict__, "stride": stride, "context_filter": context_filter})
    weights, _ = train(_demos(), cfg, epochs=1, batch=8, seed=0)
    path = tmp_path / "model.npz"
    save(path, weights, cfg, {})
    assert ImpactModel(path).config.stride == stride
    assert ImpactPolicy(path, predictor="system1").context_filter == (context_filter or "EMA")
    seen: list[tuple] = []
    original = ImpactPolicy.__call__

    def spy(self, ctx):
        ps, vs, n = ctx.strided(self.stride)
        seen.append((ctx.t, ps.copy(), vs.copy(), n, ctx.spin))
        if stride > 1:
            assert ctx.count == min(HISTORY, len(ctx.trail_positions))  # the trail holds the same states
            np.testing.assert_array_equal(ctx.trail_positions[-ctx.count:], ctx.positions[ctx.mask])
        return original(self, ctx)

    monkeypatch.setattr(ImpactPolicy, "__call__", spy)
    from spikepingpong.runtime import controller as ctl

    asked: list = []
    correction = ctl.Controller._correction

    def system2_spy(self, ctx):  # System 2 reads the EMA's context, as it was trained, whatever the stroke reads
        assert ctx.spin is None and (ctx.stroke_context is not None) == (context_filter == "EKF")
        asked.append(ctx)
        return correction(self, ctx)

    monkeypatch.setattr(ctl.Controller, "_correction", system2_spy)
    counts: list[int] = []
    for shot_index in range(3):  # a session a shot: each call is matched to its own shot's frames
        seen.clear()
        root = tmp_path / f"ds{shot_index}"
        scfg = SessionConfig(shots=1, first=shot_index, seed=4343, stroke=str(path), spike=False,
                             measure_spikes=False, camera="model", system2="shipped")
        shot = run_session(scfg, recorder=make_recorder(root, scfg.scenario, scfg.seed, "system1", "shipped",
                                                        "impact")).shots[0]
        assert seen
        times = np.array([f.t_exposure for f in shot.run.frames])
        m = EpisodeDataset(root).measurements(0)
        meas = {c: m.column(c).to_numpy(zero_copy_only=False)
                for c in ("accepted", "p_filtered", "v_filtered", "hit_point", "p_measured", "t_exposure")}
        meas = {c: np.stack(v) if v.dtype == object else v for c, v in meas.items()}
        spins = None
        if context_filter == "EKF":
            acc, P, V, spins = ekf_replay(meas["t_exposure"], meas["p_measured"])
            assert not np.allclose(P[acc], meas["p_filtered"][acc], atol=1e-3)  # not the EMA's states
            meas.update(accepted=acc, p_filtered=P, v_filtered=V)
        for t, ps, vs, n, spin in seen:
            j = np.flatnonzero(times == t)
            assert j.size == 1
            pos, vel, mask, _ = context_at(meas, int(j[0]), HISTORY, stride)
            assert int(mask.sum()) == n
            np.testing.assert_allclose(pos, ps, atol=1e-9)
            np.testing.assert_allclose(vel, vs, atol=1e-9)
            if spins is None:
                assert spin is None  # System 1's EMA has no spin
            else:
                np.testing.assert_allclose(spin, spins[j[0]], atol=1e-9)
            counts.append(n)
    assert max(counts) == HISTORY and min(counts) < HISTORY  # full contexts, and the short ones early on
    assert asked  # the shipped System 2 was asked


def test_the_ekf_run_again_on_recorded_measurements_gives_the_states_it_recorded(random_demos):
    """On a dataset the physics predictor recorded (its filter is the EKF), `ekf_replay` of the measurements
    gives back the recorded filter states, frame by frame, and which measurements were taken."""
    from spikepingpong.data.dataset import EpisodeDataset
    from spikepingpong.training.impact import ekf_replay

    root, _ = random_demos
    ds = EpisodeDataset(root)
    for i in range(len(ds.episode_rows())):
        m = ds.measurements(i)
        col = {c: m.column(c).to_numpy(zero_copy_only=False)
               for c in ("accepted", "p_filtered", "v_filtered", "p_measured", "t_exposure")}
        col = {c: np.stack(v) if v.dtype == object else v for c, v in col.items()}
        acc, P, V, W = ekf_replay(col["t_exposure"], col["p_measured"])
        np.testing.assert_array_equal(acc, col["accepted"])
        np.testing.assert_allclose(P[acc], col["p_filtered"][acc], atol=1e-9)
        np.testing.assert_allclose(V[acc], col["v_filtered"][acc], atol=1e-9)
        assert np.all(np.isfinite(W[acc]))


def test_fine_tuning_refuses_states_of_another_filter_and_keeps_an_ekf_models_own(random_demos, tmp_path):
    """A model trained on System 1's EMA states is not fine-tuned on the EKF states a physics-predictor
    dataset holds; one trained on EKF states is fine-tuned on the EKF's (by default, and so recorded)."""
    root, _ = random_demos  # recorded with the physics predictor: EKF states
    weights, _ = train(_demos(), TINY, epochs=1, batch=8, seed=0)
    ema = tmp_path / "ema.npz"
    save(ema, weights, TINY, {})
    with pytest.raises(ValueError, match="EMA states"):
        fit_and_save(root, tmp_path / "tuned.npz", epochs=1, batch=8, init=ema)
    ekf = tmp_path / "ekf.npz"
    save(ekf, weights, replace(TINY, predictor="physics"), {})
    fit_and_save(root, tmp_path / "tuned.npz", epochs=1, batch=8, init=ekf)
    assert ImpactModel(tmp_path / "tuned.npz").config.predictor == "physics"
