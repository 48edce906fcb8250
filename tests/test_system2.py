"""System 2: the numpy forward pass is the torch model's, checkpoints round-trip with their normaliser and
refuse a mismatch, training learns, the split keeps episodes whole, and the correction moves the paddle
by D in the face frame (the label's sign and frame)."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong.perception.ema import HISTORY
from spikepingpong.perception.system2 import System2Config, System2Correction, System2Model, features, forward
from spikepingpong.training.system2 import (
    Samples,
    _subset,
    build_net,
    normaliser,
    save,
    split_of,
    train,
)

SMALL = System2Config(d_model=16, heads=2, layers=1, ff=32, hidden=32, dropout=0.0)


def _samples(n=120, seed=0):
    """Flights towards the robot whose label is a known smooth function of the state (learnable)."""
    rng = np.random.default_rng(seed)
    k = HISTORY
    t = np.arange(k) / 60.0
    p0 = np.c_[rng.uniform(-0.3, 0.3, n), rng.uniform(0.2, 0.6, n), rng.uniform(0.1, 0.4, n)]
    v = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-6, -4, n), rng.uniform(-1, 1, n)]
    pos = p0[:, None] + v[:, None] * t[None, :, None]
    vel = np.repeat(v[:, None], k, axis=1)
    mask = np.ones((n, k), bool)
    mask[: n // 10, :3] = False  # some with a short history
    pos[~mask] = 0.0
    vel[~mask] = 0.0
    hit = np.c_[p0[:, 0] + 0.2 * v[:, 0], np.full(n, -1.0), p0[:, 2]]
    label = np.c_[40 * v[:, 0] + 5, -8 * (v[:, 1] + 5) + 30 * v[:, 2]]
    keys = np.c_[np.zeros(n, int), np.arange(n)]
    split = np.array([split_of(0, i) for i in range(n)])
    return Samples(pos, vel, mask, hit, label, label + rng.normal(0, 0.3, (n, 2)), keys, split)


def test_numpy_forward_matches_the_torch_model():
    torch = pytest.importorskip("torch")
    s = _samples(16)
    norm = normaliser(s)
    net = build_net(SMALL).eval()
    w = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    xp, xv, xh = features(s.positions, s.velocities, s.mask, s.hit, norm)
    with torch.no_grad():
        ref = net(*(torch.as_tensor(a, dtype=torch.float32) for a in (xp, xv, xh))).numpy()
    np.testing.assert_allclose(forward(w, SMALL, xp, xv, xh), ref, atol=1e-5)


def test_training_lowers_the_validation_loss_and_the_checkpoint_round_trips(tmp_path):
    s = _samples(160)
    weights, hist = train(s, SMALL, epochs=40, seed=0)
    assert min(hist["val_loss"]) < 0.3 * hist["val_loss"][0]
    path = tmp_path / "s2.npz"
    save(path, weights, SMALL, {"data": "synthetic"})
    model = System2Model(path)
    assert model.card == {"data": "synthetic"} and model.config == SMALL
    va = s.part("val")
    pred = model.predict(va.positions, va.velocities, va.mask, va.hit)
    # the normaliser travels inside: raw units in, mm out, close to the truth of the learnable function
    assert np.mean(np.abs(pred - va.label)) < 0.5 * np.mean(np.abs(va.label - va.label.mean(0)))
    np.testing.assert_allclose(model.norm["v_mean"], normaliser(s.part("train"))["v_mean"])
    again = System2Model(path).predict(va.positions, va.velocities, va.mask, va.hit)
    np.testing.assert_array_equal(pred, again)
    # the compiled single-context path the controller calls is the same function
    one = np.array([model.predict_one(a, b, c, d) for a, b, c, d in zip(va.positions, va.velocities, va.mask, va.hit,
                                                                        strict=True)])
    np.testing.assert_allclose(one, pred, atol=1e-9)


def test_the_compiled_pass_reads_float32_weights_exactly_and_float64_ones_as_they_are(tmp_path):
    """torch-trained weights are float32 values: the controller's pass reads them as float32 (half the bytes)
    and gives what the float64 batched pass gives; a checkpoint whose weights are not float32 values keeps
    float64; either way a NaN in the input comes out as NaN (the controller drops it), not as a number."""
    s = _samples(40)
    weights, _ = train(s, SMALL, epochs=2, seed=0)
    rng = np.random.default_rng(3)
    va = s.part("val")
    for name, w in (("f32", weights),
                    ("f64", {k: np.asarray(v, np.float64) * (1 + 1e-9 * rng.standard_normal(np.shape(v)))
                             for k, v in weights.items()})):
        path = tmp_path / f"{name}.npz"
        save(path, w, SMALL, {})
        model = System2Model(path)
        assert model._packed[0][0].dtype == (np.float32 if name == "f32" else np.float64)
        pred = model.predict(va.positions, va.velocities, va.mask, va.hit)
        one = np.array([model.predict_one(a, b, c, d) for a, b, c, d in zip(va.positions, va.velocities, va.mask,
                                                                            va.hit, strict=True)])
        np.testing.assert_allclose(one, pred, rtol=0, atol=1e-9)
        bad = va.hit[0].copy()
        bad[1] = np.nan
        assert np.isnan(model.predict_one(va.positions[0], va.velocities[0], va.mask[0], bad)).all()


def test_mismatched_or_broken_checkpoints_are_refused(tmp_path):
    s = _samples(40)
    weights, _ = train(s, SMALL, epochs=2, seed=0)
    path = tmp_path / "s2.npz"
    save(path, weights, SMALL, {})
    with pytest.raises(ValueError, match="physics"):
        System2Correction(path, predictor="physics")  # trained for System 1's point
    other = tmp_path / "k5.npz"
    k5 = System2Config(**{**SMALL.__dict__, "k": 5})
    w5 = {k: v.detach().numpy() for k, v in build_net(k5).state_dict().items()}
    w5.update({k: v for k, v in weights.items() if k.startswith("norm.")})
    save(other, w5, k5, {})
    with pytest.raises(ValueError, match="K = 5"):
        System2Correction(other)
    no_norm = tmp_path / "no_norm.npz"
    save(no_norm, {k: v for k, v in weights.items() if not k.startswith("norm.")}, SMALL, {})
    with pytest.raises(ValueError, match="normaliser"):
        System2Model(no_norm)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a System 2 checkpoint"):
        System2Model(junk)
    nan = tmp_path / "nan.npz"
    save(nan, {k: v * np.nan if k == "head.3.bias" else v for k, v in weights.items()}, SMALL, {})
    with pytest.raises(ValueError, match="non-finite"):
        System2Model(nan)
    short = tmp_path / "short.npz"
    save(short, {k: v for k, v in weights.items() if k != "layers.0.ff1.weight"}, SMALL, {})
    with pytest.raises(ValueError, match="do not fit"):
        System2Model(short)


@pytest.mark.parametrize("predictor", ["system1", "physics"])
def test_each_shipped_model_corrects_its_own_predictor_and_carries_its_card(predictor):
    import json

    from spikepingpong.perception.system2 import SHIPPED, load_correction
    from spikepingpong.runtime.contact_eval import DEFAULT_SEED

    corr = load_correction("shipped", predictor)
    card = corr.model.card
    assert card["predictor"] == predictor and card["figures"]["test"]["system2"]["n"] > 0
    assert json.loads(SHIPPED[predictor].with_suffix(".card.json").read_text()) == json.loads(json.dumps(card))
    if "contacts" in card["split"]:  # cards since the count by contact (the older one counts contexts)
        assert sum(card["split"]["contacts"].values()) >= 1000  # the paper's 1,000 labelled contacts
    assert DEFAULT_SEED not in card["session_seeds"]
    other = {"system1": "physics", "physics": "system1"}[predictor]
    with pytest.raises(ValueError, match=predictor):
        System2Correction(SHIPPED[predictor], predictor=other)


def test_max_train_takes_whole_contacts_and_keeps_the_held_out_parts():
    """--max-train counts contacts, not contexts: with --plans all a contact gives one sample per plan."""
    base = _samples(60)
    order = np.random.default_rng(1).permutation(60)  # dataset order is not key order
    reps = np.repeat(order, 7)  # 7 plans per contact, as with --plans all
    s = Samples(*(getattr(base, f)[reps] for f in Samples.__dataclass_fields__))
    sub = _subset(s, 10)
    train_keys = {tuple(k) for k in sub.keys[sub.split == "train"]}
    first = []
    for k, p in zip(s.keys, s.split, strict=True):
        if p == "train" and tuple(k) not in first:
            first.append(tuple(k))
    assert train_keys == set(first[:10])
    assert (sub.split == "train").sum() == 70  # every plan of each kept contact
    for part in ("val", "test"):
        assert (sub.split == part).sum() == (s.split == part).sum()


def test_the_split_keeps_each_episode_in_one_part():
    parts = {(seed, shot): split_of(seed, shot) for seed in range(3) for shot in range(2000)}
    assert all(split_of(a, b) == p for (a, b), p in parts.items())  # fixed
    share = {p: sum(v == p for v in parts.values()) / len(parts) for p in ("train", "val", "test")}
    assert abs(share["train"] - 0.70) < 0.03 and abs(share["val"] - 0.15) < 0.03 and abs(share["test"] - 0.15) < 0.03
    s = _samples(200)
    seen = {}
    for key, p in zip(map(tuple, s.keys), s.split, strict=True):
        assert seen.setdefault(key, p) == p


def test_a_constant_correction_moves_the_paddle_by_d_in_the_face_frame():
    from spikepingpong.perception.calibration import Intrinsics
    from spikepingpong.perception.system1 import system1_predict
    from spikepingpong.runtime.controller import Controller
    from spikepingpong.sim.camera import CameraConfig

    cfg = CameraConfig()
    intr = Intrinsics(cfg.K, np.zeros(5), cfg.width, cfg.height)
    d_mm = np.array([12.0, -7.0])
    calls = []
    plain = Controller(intr, np.eye(4))
    shifted = Controller(intr, np.eye(4), correction=lambda ctx: calls.append(1) or d_mm)
    pred = system1_predict(np.array([0.05, -0.2, 0.25]), np.array([0.0, -4.0, 0.3]), 0.0)
    assert pred.hittable
    for ctl in (plain, shifted):
        for k in range(10):
            ctl._hist.append((np.array([0.05, 0.3 - 0.07 * k, 0.25]), np.array([0.0, -4.0, 0.3])))
        assert ctl._maybe_plan(pred, None, pred.time - 0.5, ctl._context(pred, 0.0))
    R = shifted._stroke_R
    moved = R.T @ (shifted.aim - plain.aim) * 1000.0  # in the paddle frame, mm
    np.testing.assert_allclose(moved, [d_mm[0], d_mm[1], 0.0], atol=1e-9)
    np.testing.assert_allclose(shifted._frame_correction, d_mm)
    assert len(calls) == 1
    # the same prediction again: no re-plan, and System 2 is not asked
    assert not shifted._maybe_plan(pred, None, pred.time - 0.49, shifted._context(pred, 0.01))
    assert len(calls) == 1
    # mid-swing (after the commit point) it is not asked again
    shifted.plan = type("P", (), {"t_hit": pred.time})()
    assert not shifted._maybe_plan(pred, None, pred.time - 0.01, shifted._context(pred, 0.0))
    assert len(calls) == 1


def test_a_fixed_stroke_correction_under_another_stroke_keeps_its_shift_in_the_new_face_plane():
    from spikepingpong.control.strike import DEFAULT_STROKE_DEG, stroke_orientation
    from spikepingpong.perception.calibration import Intrinsics
    from spikepingpong.perception.system1 import system1_predict
    from spikepingpong.runtime.controller import Controller, FixedStroke
    from spikepingpong.sim.camera import CameraConfig

    cfg = CameraConfig()
    intr = Intrinsics(cfg.K, np.zeros(5), cfg.width, cfg.height)
    d_mm = np.array([12.0, -7.0])

    class Fixed:  # D in the fixed stroke's face frame, as System 2 is trained
        face_stroke_deg = DEFAULT_STROKE_DEG

        def __call__(self, ctx):
            return d_mm

    stroke = FixedStroke((22.0, 52.0, 15.0))
    plain = Controller(intr, np.eye(4), stroke_policy=stroke)
    shifted = Controller(intr, np.eye(4), stroke_policy=stroke, correction=Fixed())
    pred = system1_predict(np.array([0.05, -0.2, 0.25]), np.array([0.0, -4.0, 0.3]), 0.0)
    for ctl in (plain, shifted):
        for k in range(10):
            ctl._hist.append((np.array([0.05, 0.3 - 0.07 * k, 0.25]), np.array([0.0, -4.0, 0.3])))
        assert ctl._maybe_plan(pred, None, pred.time - 0.5, ctl._context(pred, 0.0))
    shift = stroke_orientation(DEFAULT_STROKE_DEG, plain.config.strike.mount)[:, :2] @ d_mm / 1000.0
    R = shifted._stroke_R
    moved = shifted.aim - plain.aim
    np.testing.assert_allclose(moved, R[:, :2] @ (R[:, :2].T @ shift), atol=1e-12)  # its part in this face
    assert abs(moved @ R[:, 2]) < 1e-12 and np.linalg.norm(moved) > 0.9 * np.linalg.norm(shift)


def test_cli_refuses_what_it_cannot_use(tmp_path, capsys):
    from spikepingpong.cli import main

    assert main(["train", "system2", str(tmp_path / "none")]) == 2
    assert "none" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["train", "system2", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "empty" in err
    assert main(["eval", "contact", "--shots", "0"]) == 2
    assert main(["demo", "--system2", str(tmp_path / "missing.npz"), "--shots", "1"]) == 2
    assert "missing.npz" in capsys.readouterr().err


def test_eval_contact_reports_the_table_columns_beside_the_papers():
    from spikepingpong.runtime.contact_eval import ROWS, run

    res = run(shots=2, seed=7000, rows=(ROWS[0],))
    row = res["system1"]
    assert set(row) >= {"mae_mm", "rmse_mm", "mae_lateral_mm", "mae_vertical_mm", "hit_rate", "n"}
    assert 0 <= row["hit_rate"] <= 1 and row["n"] <= 2
    if row["n"]:
        assert row["rmse_mm"] >= row["mae_mm"] >= 0
    assert res["paper"]["system1+system2"]["mae_mm"] == 12.34


def test_a_label_is_the_measured_offset_plus_the_correction_that_ran_with_the_plans_context():
    import pyarrow as pa

    from spikepingpong.control.strike import DEFAULT_STROKE_DEG
    from spikepingpong.training.system2 import _episode_sample

    n = 14
    t = np.arange(n) / 60.0
    accepted = np.ones(n, bool)
    accepted[[1, 5]] = False  # refused measurements are not history
    p = np.c_[np.zeros(n), 1.0 - 5 * t, 0.3 + 0 * t]
    v = np.tile([0.0, -5.0, 0.0], (n, 1))
    new_plan = np.zeros(n, bool)
    new_plan[[6, 9]] = True  # the last plan is frame 9
    corr = np.zeros((n, 2))
    corr[9] = [4.0, -3.0]
    hit = np.tile([0.05, -1.57, 0.25], (n, 1))
    col = lambda a: pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])  # noqa: E731
    table = pa.table({"accepted": accepted, "p_filtered": col(p), "v_filtered": col(v), "hit_point": col(hit),
                      "new_plan": new_plan, "correction_mm": col(corr)})

    class DS:
        def measurements(self, i):
            return table

    row = {"hit": True, "stroke_deg": list(DEFAULT_STROKE_DEG),
           "spike": {"ok": True, "measured_mm": [10.0, 2.0]}, "truth": {"contact_offset_mm": [9.5, 2.5]}}
    [(pos, vel, mask, hit_at, label, truth)] = _episode_sample(DS(), 0, row, HISTORY)
    np.testing.assert_allclose(label, [14.0, -1.0])  # where the ball met the face, from the uncorrected point
    np.testing.assert_allclose(truth, [13.5, -0.5])
    real = np.flatnonzero(accepted[:10])[-HISTORY:]  # frames 0..9 without 1 and 5: eight states
    assert mask.sum() == len(real) == 8 and not mask[:2].any()  # zeros in front, as StrokeContext
    np.testing.assert_allclose(pos[mask], p[real])
    # every plan, each labelled from its own predicted point: here the point did not move, so the same label
    every = _episode_sample(DS(), 0, row, HISTORY, plans="all")
    assert len(every) == 2 and all(np.allclose(s[4], [14.0, -1.0]) for s in every)
    assert every[0][2].sum() == 5  # frame 6's context: frames 0, 2, 3, 4, 6
    assert _episode_sample(DS(), 0, {**row, "stroke_deg": [20.0, 60.0, 0.0]}, HISTORY).startswith("another stroke")
    assert _episode_sample(DS(), 0, {**row, "spike": {"ok": False}}, HISTORY) == "no spike label"
    # where the aim was out of the arm's reach the paddle's centre was moved off it (reach_shift_mm): the
    # ball met the face that much off its centre, and the label adds it back
    shift = np.zeros((n, 2))
    shift[9] = [-7.0, 20.0]
    table = table.append_column("reach_shift_mm", col(shift))
    [(_, _, _, _, label, truth)] = _episode_sample(DS(), 0, row, HISTORY)
    np.testing.assert_allclose(label, [7.0, 19.0])
    np.testing.assert_allclose(truth, [6.5, 19.5])


def test_a_checkpoint_whose_metadata_is_not_an_object_is_refused_clearly(tmp_path):
    from spikepingpong.perception.checkpoint import write_npz
    from spikepingpong.perception.impact import ImpactModel

    bad = tmp_path / "list_meta.npz"
    write_npz(bad, [1, 2, 3], {"w": np.zeros(2)})  # type: ignore[arg-type]
    for load in (System2Model, ImpactModel):
        with pytest.raises(ValueError, match="not an object"):
            load(bad)


TIMING = System2Config(**{**SMALL.__dict__, "output": "paddle_face_mm+dt_ms"})


def _timed_samples(n=160, seed=0):
    """_samples with a third label, the hit time's correction (ms), a smooth function of the state."""
    s = _samples(n, seed)
    v = s.velocities[:, -1]
    dt = np.c_[-12.0 * (v[:, 1] + 5) + 4 * v[:, 2] + 20]
    return Samples(s.positions, s.velocities, s.mask, s.hit, np.c_[s.label, dt], np.c_[s.truth, dt], s.keys, s.split)


def test_a_timing_model_answers_d_and_dt_and_round_trips(tmp_path):
    torch = pytest.importorskip("torch")
    s = _timed_samples()
    with pytest.raises(ValueError, match="3 columns for a model of 2 outputs"):
        train(s, SMALL, epochs=1)
    net = build_net(TIMING).eval()
    w = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    xp, xv, xh = features(s.positions[:8], s.velocities[:8], s.mask[:8], s.hit[:8], normaliser(s))
    with torch.no_grad():
        ref = net(*(torch.as_tensor(a, dtype=torch.float32) for a in (xp, xv, xh))).numpy()
    assert ref.shape == (8, 3)
    np.testing.assert_allclose(forward(w, TIMING, xp, xv, xh), ref, atol=1e-5)
    weights, hist = train(s, TIMING, epochs=40, seed=0)
    assert min(hist["val_loss"]) < 0.3 * hist["val_loss"][0] and len(hist["val_dt_mae_ms"]) == 40
    path = tmp_path / "s2t.npz"
    save(path, weights, TIMING, {"data": "synthetic"})
    corr = System2Correction(path)
    va = s.part("val")
    pred = corr.model.predict(va.positions, va.velocities, va.mask, va.hit)
    assert pred.shape == (len(va), 3)
    spread = np.mean(np.abs(va.label[:, 2] - va.label[:, 2].mean()))
    assert np.mean(np.abs(pred[:, 2] - va.label[:, 2])) < 0.5 * spread  # it learnt the time, in ms
    one = corr.model.predict_one(va.positions[0], va.velocities[0], va.mask[0], va.hit[0])
    np.testing.assert_allclose(one, pred[0], atol=1e-9)
    with pytest.raises(ValueError, match="output"):
        System2Config(output="paddle_face_mm+dt_s")


def _planning_controller(correction=None, **config):
    from spikepingpong.perception.calibration import Intrinsics
    from spikepingpong.perception.system1 import system1_predict
    from spikepingpong.runtime.controller import Controller, ControllerConfig
    from spikepingpong.sim.camera import CameraConfig

    cfg = CameraConfig()
    ctl = Controller(Intrinsics(cfg.K, np.zeros(5), cfg.width, cfg.height), np.eye(4), ControllerConfig(**config),
                     correction=correction)
    pred = system1_predict(np.array([0.05, -0.2, 0.25]), np.array([0.0, -4.0, 0.3]), 0.0)
    assert pred.hittable
    for k in range(10):
        ctl._hist.append((np.array([0.05, 0.3 - 0.07 * k, 0.25]), np.array([0.0, -4.0, 0.3])))
    return ctl, pred


def test_a_hit_time_correction_moves_when_the_plan_meets_the_ball():
    """A System 2 that answers (D, dt): the backswing and the swing aim at the predictor's time plus dt,
    the point on the face moves by D as before, and a re-plan is still judged on the predictor's own
    prediction (System 2 asked once per plan)."""
    d = np.array([5.0, -3.0, 40.0])  # mm, mm, ms: the ball comes 40 ms later than System 1 says
    calls = []
    plain, pred = _planning_controller()
    timed, _ = _planning_controller(lambda ctx: calls.append(1) or d)
    now = pred.time - 0.5
    for ctl in (plain, timed):
        assert ctl._maybe_plan(pred, None, now, ctl._context(pred, 0.0))
    assert plain.aim_time == pred.time
    assert timed.aim_time == pytest.approx(pred.time + 0.040, abs=1e-12)
    np.testing.assert_allclose(timed._frame_correction, d[:2])
    assert timed._frame_dt_ms == pytest.approx(40.0)
    moved = timed._stroke_R.T @ (timed.aim - plain.aim) * 1000.0
    np.testing.assert_allclose(moved, [5.0, -3.0, 0.0], atol=1e-9)
    # the same prediction a frame later: no re-plan, System 2 not asked again
    assert not timed._maybe_plan(pred, None, now + 0.016, timed._context(pred, 0.016))
    assert len(calls) == 1
    # once the swing is due (swing_s before the corrected time, not the predictor's) it meets the ball then
    swing_at = pred.time + 0.040 - timed.config.swing_s - timed.config.command_lead_s + 0.001
    early = swing_at - 0.035  # due for System 1's own time, not yet for the corrected one
    assert plain._swing_due(pred, early)
    assert not timed._maybe_plan(pred, None, early, timed._context(pred, early))  # judged on the corrected time
    assert timed.plan is None and len(calls) == 1
    assert timed._maybe_plan(pred, None, swing_at, timed._context(pred, swing_at))
    assert timed.plan is not None and timed.plan.t_hit == pytest.approx(pred.time + 0.040, abs=1e-12)


def test_an_unusable_hit_time_correction_is_refused_whole_and_the_last_usable_one_kept():
    from spikepingpong.perception.system1 import HitPrediction

    for bad in ([5.0, -3.0, 400.0], [5.0, -3.0, -400.0], [5.0, -3.0, np.nan], [1.0, 2.0, 3.0, 4.0]):
        answers = [np.array(bad)]
        ctl, pred = _planning_controller(lambda ctx, a=answers: a[-1], max_time_correction_s=0.35)
        assert ctl._maybe_plan(pred, None, pred.time - 0.5, ctl._context(pred, 0.0))
        assert ctl.aim_time == pred.time and np.all(ctl._frame_correction == 0)  # none usable yet: none
        # a usable answer, then an unusable one at a re-plan: the plan keeps the last usable correction
        answers.append(np.array([4.0, 1.0, 60.0]))
        moved = HitPrediction(pred.point + [0.01, 0, 0], pred.time + 0.005, pred.rebounds, True)
        assert ctl._maybe_plan(moved, None, pred.time - 0.48, ctl._context(moved, 0.02))
        assert ctl.aim_time == pytest.approx(moved.time + 0.060, abs=1e-12)
        answers.append(np.array(bad))
        again = HitPrediction(pred.point + [0.02, 0, 0], pred.time + 0.010, pred.rebounds, True)
        assert ctl._maybe_plan(again, None, pred.time - 0.46, ctl._context(again, 0.04))
        assert ctl.aim_time == pytest.approx(again.time + 0.060, abs=1e-12)
        np.testing.assert_allclose(ctl._frame_correction, [4.0, 1.0])


def test_the_hit_time_label_is_the_measured_crossing_less_each_plans_predicted_time():
    import pyarrow as pa

    from spikepingpong.constants import HITTING_PLANE_Y
    from spikepingpong.control.strike import DEFAULT_STROKE_DEG
    from spikepingpong.training.system2 import _episode_sample

    n = 20
    t = np.arange(n) / 60.0
    y0, vy = HITTING_PLANE_Y + 1.2, -4.0  # crosses the plane at t = 0.3 s
    p = np.c_[0.1 + 0 * t, y0 + vy * t, 0.3 - 0.5 * 9.81 * t**2 + 1.0 * t]
    p[18:, 1] = p[17, 1] - vy * (t[18:] - t[17])  # met by the paddle just before the plane, and back
    v = np.tile([0.0, vy, 0.0], (n, 1))
    new_plan = np.zeros(n, bool)
    new_plan[[5, 9]] = True
    hit_time = np.full(n, np.nan)
    hit_time[5], hit_time[9] = 0.25, 0.28  # System 1 early by 50 and 20 ms
    col = lambda a: pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])  # noqa: E731
    table = pa.table({"accepted": np.ones(n, bool), "p_filtered": col(p), "v_filtered": col(v),
                      "hit_point": col(np.tile([0.1, HITTING_PLANE_Y, 0.25], (n, 1))), "new_plan": new_plan,
                      "correction_mm": col(np.zeros((n, 2))), "t_exposure": t, "p_measured": col(p),
                      "hit_time": hit_time})

    class DS:
        def measurements(self, i):
            return table

    row = {"hit": True, "stroke_deg": list(DEFAULT_STROKE_DEG), "spike": {"ok": True, "measured_mm": [10.0, 2.0]},
           "truth": {"contact_offset_mm": [9.5, 2.5], "crossing_time_s": 0.3}}
    first, last = _episode_sample(DS(), 0, row, HISTORY, plans="all", timing=True)
    np.testing.assert_allclose(first[4], [10.0, 2.0, 50.0], atol=1e-6)
    np.testing.assert_allclose(last[4], [10.0, 2.0, 20.0], atol=1e-6)
    np.testing.assert_allclose(last[5], [9.5, 2.5, 20.0], atol=1e-9)
    [(*_, label, _)] = _episode_sample(DS(), 0, row, HISTORY)  # without timing: D alone, as before
    assert label.shape == (2,)
    table = table.drop_columns(["hit_time"])
    assert "hit_time" in _episode_sample(DS(), 0, row, HISTORY, timing=True)
