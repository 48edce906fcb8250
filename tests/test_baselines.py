"""The baselines: ACT and Diffusion Policy, their schedulers, checkpoints, the chunk they act with and the
controller that plays it back."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from spikepingpong import constants as C  # noqa: E402
from spikepingpong.control.chunk import CHUNK_DT_S, CHUNK_ROWS, ChunkPlan, sample_chunk  # noqa: E402
from spikepingpong.control.kinematics import fk_paddle  # noqa: E402
from spikepingpong.control.strike import READY_Q, plan_strike  # noqa: E402
from spikepingpong.models import chunk_policy as CP  # noqa: E402
from spikepingpong.models.act import ActConfig, ActNet  # noqa: E402
from spikepingpong.models.diffusion import (  # noqa: E402
    DpConfig,
    DpNet,
    sample,
    squared_cosine_alpha_bar,
    timesteps,
)
from spikepingpong.runtime import session as S  # noqa: E402
from spikepingpong.runtime.controller import SkipKind  # noqa: E402
from spikepingpong.training import baselines as B  # noqa: E402

ROWS = 8
TINY_ACT = ActConfig(rows=ROWS, dim=32, heads=4, enc_layers=1, vae_layers=1, ff=64, latent=8, dropout=0.0)
TINY_DP = DpConfig(rows=ROWS, down=(16, 32), groups=8, step_embed=16, obs_embed=16, train_steps=20, infer_steps=20)


def _demos(n=16, rows=ROWS, seed=0, images=False) -> B.ChunkDemos:
    """Synthetic demonstrations whose chunk is a smooth function of the ball's velocity and the region."""
    rng = np.random.default_rng(seed)
    k = 10
    pos = rng.normal(0, 0.3, (n, k, 3)) + [0, 1.0, 0.3]
    vel = rng.normal(0, 1.0, (n, k, 3)) + [0, -5.0, 0]
    mask = np.ones((n, k), bool)
    mask[0, :4] = False
    q = READY_Q + rng.normal(0, 0.01, (n, 6))
    target = np.array(["ABCD"[i % 4] for i in range(n)])
    ramp = np.linspace(0, 1, rows)[None, :, None]
    slope = 0.3 * np.tanh(vel[:, -1, :1] + vel[:, -1, 2:3])[:, None, :] + 0.4 * (np.arange(n) % 4 - 1.5)[:, None, None]
    chunk = READY_Q[None, None, :] + ramp * slope * np.array([1, -1, 0.5, 0.2, -0.5, 1.0])
    split = np.array(["train"] * (n - 4) + ["val"] * 4)
    img = rng.integers(0, 255, (n, 32, 48, 3), dtype=np.uint8) if images else None
    return B.ChunkDemos(pos, vel, mask, q, target, chunk, np.zeros((n, rows), bool), img,
                        np.stack([np.zeros(n, int), np.arange(n)], 1), split)


# -- the chunk ------------------------------------------------------------------------------------------
def test_a_chunk_plan_passes_through_its_rows_and_holds_at_its_ends():
    rows = READY_Q + np.sin(np.linspace(0, 3, 12))[:, None] * np.linspace(0.1, 0.6, 6)
    p = ChunkPlan(2.0, rows, 0.016)
    for j in range(12):
        np.testing.assert_allclose(p.at(2.0 + 0.016 * j)[0], rows[j], atol=1e-12)
    np.testing.assert_allclose(p.at(1.0)[0], rows[0])
    np.testing.assert_allclose(p.at(9.0)[0], rows[-1])
    assert np.all(p.at(1.0)[1] == 0) and np.all(p.at(9.0)[1] == 0)
    # the velocity is the position's derivative (a central difference inside a segment)
    t, h = 2.0 + 0.016 * 4.3, 1e-6
    np.testing.assert_allclose(p.at(t)[1], (p.at(t + h)[0] - p.at(t - h)[0]) / (2 * h), rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="non-finite"):
        ChunkPlan(0.0, np.full((4, 6), np.nan))
    with pytest.raises(ValueError, match="rows"):
        ChunkPlan(0.0, np.zeros((4, 5)))


def test_a_swing_sampled_as_a_chunk_plays_back_within_a_fraction_of_a_millimetre():
    """The action's resolution is enough: a real time-optimal swing (ruckig), sampled at 250 Hz as the
    dataset records it, chunked every 16 ms and played back, keeps the paddle within 0.5 mm of the swing's
    and its joint speeds at contact within 10 % (the learned models' own errors are degrees)."""
    plan = plan_strike(np.array([0.1, C.HITTING_PLANE_Y, 0.2]), 0.45, t_now=0.1, q_now=READY_Q)
    t = np.arange(0.0, 1.0, 0.004)
    q = np.array([plan.at(x)[0] for x in t])
    chunk, pad = sample_chunk(t, q, 0.05)
    assert chunk.shape == (CHUNK_ROWS, 6) and not pad.any()
    back = ChunkPlan(0.05, chunk)
    inside = t[(t > 0.05) & (t < back.t_end)]
    err = [np.linalg.norm(fk_paddle(back.at(x)[0])[:3, 3] - fk_paddle(plan.at(x)[0])[:3, 3]) for x in inside]
    assert max(err) < 5e-4
    qd, qd_plan = back.at(plan.t_hit)[1], plan.at(plan.t_hit)[1]
    assert np.abs(qd - qd_plan).max() < 0.1 * np.abs(qd_plan).max()


def test_sample_chunk_marks_the_rows_past_the_recording():
    t = np.arange(0, 0.2, 0.004)
    q = np.tile(np.arange(len(t))[:, None], (1, 6)).astype(float)
    chunk, pad = sample_chunk(t, q, 0.1)
    assert pad.sum() == CHUNK_ROWS - int((t[-1] - 0.1) // CHUNK_DT_S) - 1
    assert np.all(chunk[pad] == q[-1])


# -- the schedulers -------------------------------------------------------------------------------------
def test_the_squared_cosine_schedule_is_its_closed_form():
    ab = squared_cosine_alpha_bar(100)
    f = np.cos(((np.arange(101) / 100) + 0.008) / 1.008 * np.pi / 2) ** 2
    np.testing.assert_allclose(ab[:-1], (f[1:] / f[0])[:-1], rtol=1e-10)  # before the last step's 0.999 cap
    assert np.all(np.diff(ab) < 0) and 0 < ab[-1] < ab[0] < 1
    assert timesteps(100, 10) == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]


def test_ddim_with_every_step_and_eta_one_reproduces_ddpm_for_the_same_noise():
    torch.manual_seed(0)
    net = DpNet(TINY_DP).eval()
    d = _demos()
    norm = B.normaliser(d, "dp")
    t = B._tensors(d, norm, "dp")
    with torch.no_grad():
        cond = net.obs(t["xp"][:3], t["xv"][:3], t["m"][:3], t["xq"][:3], t["xg"][:3])
        g = torch.Generator().manual_seed(1)
        x = torch.randn(3, ROWS, 6, generator=g)
        noises = [torch.randn(3, ROWS, 6, generator=g) for _ in range(TINY_DP.train_steps)]
        ab = squared_cosine_alpha_bar(TINY_DP.train_steps)
        steps = list(range(TINY_DP.train_steps))[::-1]
        ddpm = sample(net, cond, x, ab, steps, noises=noises, ddpm=True)
        ddim = sample(net, cond, x, ab, steps, eta=1.0, noises=noises)
        ddim0 = sample(net, cond, x, ab, steps, eta=0.0)
    np.testing.assert_allclose(ddim.numpy(), ddpm.numpy(), atol=1e-5)
    assert np.abs(ddim0.numpy() - ddpm.numpy()).max() > 1e-3  # eta = 0 is another (deterministic) sampler


# -- training -------------------------------------------------------------------------------------------
def test_act_overfits_a_tiny_dataset_and_reproduces_a_training_chunk():
    d = _demos()
    cfg = ActConfig(**{**TINY_ACT.__dict__, "kl_weight": 1.0})
    d.split = np.array(["train"] * 14 + ["val"] * 2)
    state, norm, hist = B.train_act(d, cfg, epochs=150, batch=4, lr=1e-3)
    assert hist["train_loss"][-1] < 0.1 * hist["train_loss"][0]
    net = ActNet(cfg, with_vae=False)
    net.load_state_dict({k: torch.as_tensor(v) for k, v in state.items() if not k.startswith("vae_")})
    net.eval()
    t = B._tensors(d, norm, "act")
    with torch.no_grad():
        y, _ = net(t["xp"][:4], t["xv"][:4], t["m"][:4], t["xq"][:4], t["xg"][:4])
    pred = y.numpy() * norm["a_std"] + norm["a_mean"]
    spread = np.abs(d.chunk[:4] - d.chunk.mean(0)).mean()
    assert np.abs(pred - d.chunk[:4]).mean() < 0.2 * spread


def test_ddim_recovers_the_clean_sample_from_an_exact_noise_model():
    """The sampler's algebra: with the exact epsilon of a known clean chunk, 10 DDIM steps land on it."""
    ab = squared_cosine_alpha_bar(100)
    x0 = torch.rand(2, ROWS, 6) * 1.6 - 0.8

    def exact(x, t, cond):
        a = torch.as_tensor(ab, dtype=torch.float32)[t].reshape(-1, 1, 1)
        return (x - a.sqrt() * x0) / (1 - a).sqrt()

    out = sample(exact, None, torch.randn(2, ROWS, 6, generator=torch.Generator().manual_seed(0)), ab,
                 timesteps(100, 10))
    np.testing.assert_allclose(out.numpy(), x0.numpy(), atol=1e-5)


def test_diffusion_policy_overfits_a_demonstration_and_samples_it_back():
    """Its epsilon loss falls far below its initial value, and DDIM-10 from fresh noise gives the
    demonstration's chunk back through the de-normalisation (conditioning several demonstrations apart
    takes far more steps than a unit test has: the held-out figures are the real check)."""
    d = _demos(n=4).select(np.array([1] * 5))  # one demonstration, four noises a step
    d.split = np.array(["train"] * 4 + ["val"])
    cfg = DpConfig(**{**TINY_DP.__dict__, "down": (32, 64)})
    state, norm, hist = B.train_dp(d, cfg, epochs=800, batch=4, lr=1e-3, warmup=10)
    assert np.mean(hist["train_loss"][-50:]) < 0.25 * np.mean(hist["train_loss"][:10])
    net = DpNet(cfg)
    net.load_state_dict({k: torch.as_tensor(v) for k, v in state.items()})
    net.eval()
    t = B._tensors(d, norm, "dp")
    with torch.no_grad():
        cond = net.obs(t["xp"][:1], t["xv"][:1], t["m"][:1], t["xq"][:1], t["xg"][:1]).expand(3, -1)
        x = torch.randn(3, ROWS, 6, generator=torch.Generator().manual_seed(0))
        y = sample(net, cond, x, squared_cosine_alpha_bar(cfg.train_steps), timesteps(20, 10)).numpy()
    pred = (y + 1) / 2 * (norm["a_max"] - norm["a_min"]) + norm["a_min"]
    other = np.abs(d.chunk[0] - _demos(n=4).chunk[[0, 2, 3]]).mean()  # how far the other strokes are
    assert np.abs(pred - d.chunk[0]).mean() < 0.2 * other


# -- checkpoints ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind,vision", [("act", False), ("act", True), ("dp", False), ("dp", True)])
def test_a_checkpoint_round_trips_with_its_normaliser_and_refuses_a_mismatch(tmp_path, kind, vision):
    d = _demos(images=vision)
    base = TINY_ACT if kind == "act" else TINY_DP
    cfg = type(base)(**{**base.__dict__, "vision": vision, "image_size": (48, 32)})
    train = B.train_act if kind == "act" else B.train_dp
    state, norm, _ = train(d, cfg, epochs=1)
    path = tmp_path / "m.npz"
    CP.save(path, kind, cfg, state, norm, {"session_seeds": [7]})
    model = CP.ChunkModel(path)
    assert not any(k.startswith("vae_") for k in model.net.state_dict())  # the VAE encoder is not shipped
    # raw units in, radians out: the normalisers are applied by the model itself
    net = CP.build(kind, cfg)
    net.load_state_dict({k: torch.as_tensor(np.asarray(v, np.float32)) for k, v in state.items()
                         if not k.startswith("vae_")})
    net.eval()
    t = B._tensors(d, norm, kind)
    img = None if not vision else ((t["image"][:2].float() / 255 - t["img_mean"]) / t["img_std"]).permute(0, 3, 1, 2)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    with torch.no_grad():
        if kind == "act":
            y, _ = net(t["xp"][:2], t["xv"][:2], t["m"][:2], t["xq"][:2], t["xg"][:2], img)
            want = y.numpy() * norm["a_std"] + norm["a_mean"]
        else:
            cond = net.obs(t["xp"][:2], t["xv"][:2], t["m"][:2], t["xq"][:2], t["xg"][:2], img)
            x = torch.randn(2, ROWS, 6, generator=g1)
            y = sample(net, cond, x, model.alpha_bar, model.steps).clamp(-1, 1).numpy()
            want = (y + 1) / 2 * (norm["a_max"] - norm["a_min"]) + norm["a_min"]
    got = model.predict_batch(d.positions[:2], d.velocities[:2], d.mask[:2], d.q[:2], d.target[:2],
                              None if not vision else d.image[:2], g2)
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert CP.is_chunk_checkpoint(path)
    # a config that does not fit the weights, a missing normaliser, NaN weights: refused by name
    bigger = type(cfg)(**{**cfg.__dict__, ("rows" if kind == "act" else "obs_embed"): 16 if kind == "act" else 24})
    CP.save(tmp_path / "bad.npz", kind, bigger, state, norm, {})
    with pytest.raises(ValueError, match="do not fit"):
        CP.ChunkModel(tmp_path / "bad.npz")
    CP.save(tmp_path / "nonorm.npz", kind, cfg, state, {k: v for k, v in norm.items() if k != "v_std"}, {})
    with pytest.raises(ValueError, match="normaliser"):
        CP.ChunkModel(tmp_path / "nonorm.npz")
    nan = {k: np.full_like(v, np.nan) if i == 0 else v for i, (k, v) in enumerate(state.items())}
    CP.save(tmp_path / "nan.npz", kind, cfg, nan, norm, {})
    with pytest.raises(ValueError, match="non-finite"):
        CP.ChunkModel(tmp_path / "nan.npz")
    with pytest.raises(ValueError, match="filter states"):
        CP.ChunkPolicy(path, predictor="physics")
    # bad input: a clear error, not torch's
    with pytest.raises(ValueError, match="positions"):
        model.predict(d.positions[0, :5], d.velocities[0], d.mask[0], d.q[0], "A", None if not vision else d.image[0])
    with pytest.raises(ValueError, match="target"):
        model.predict(d.positions[0], d.velocities[0], d.mask[0], d.q[0], "E", None if not vision else d.image[0])
    if vision:
        with pytest.raises(ValueError, match="images"):
            model.predict(d.positions[0], d.velocities[0], d.mask[0], d.q[0], "A", np.zeros((120, 160, 3), np.uint8))


# -- the controller and the demonstrations --------------------------------------------------------------
class _Oracle:
    """A chunk policy that answers a given chunk (the demonstration's own), after a declared latency."""

    chunk, chunk_dt_s, revise, wants_image = True, CHUNK_DT_S, False, False

    def __init__(self, rows, latency_s=0.0):
        self.rows, self.latency_s, self.calls = rows, latency_s, []

    def __call__(self, ctx):
        self.calls.append(ctx)
        return self.rows


@pytest.fixture(scope="module")
def random_demos(tmp_path_factory):
    """A tiny dataset the way `collect --stroke random --images` records it (System 1's states)."""
    root = tmp_path_factory.mktemp("baselines") / "ds"
    cfg = S.SessionConfig(shots=12, seed=4545, stroke="random", spike=False, measure_spikes=False,
                          image_size=(80, 60))
    rec = S.make_recorder(root, cfg.scenario, cfg.seed, "system1", "none", "random", image_size=(80, 60))
    return root, cfg, S.run_session(cfg, recorder=rec)


def test_a_demonstrations_own_chunk_replays_its_own_joint_commands_and_contact(random_demos, monkeypatch):
    """The chunk means the same in collection and deployment: the chunk extracted from a recorded
    demonstration, answered at the same decision, makes the controller send the demonstration's own
    commands (to the chunk's resolution) and meet the ball when and where it did."""
    root, cfg, session = random_demos
    demos, info = B.extract(root, images=True)
    assert len(demos) >= 1 and info["predictor"] == "system1"
    assert demos.image is not None and demos.image.shape[1:] == (60, 80, 3) and demos.image.mean() > 5
    key = tuple(demos.keys[0])
    shot = next(s for s in session.shots if s.index == key[1])
    oracle = _Oracle(demos.chunk[0])
    monkeypatch.setattr(S, "make_policy", lambda spec, c: oracle)
    redo = S.run_session(S.SessionConfig(shots=1, first=key[1], seed=key[0], stroke="random", spike=False,
                                         measure_spikes=False)).shots[0]
    assert len(oracle.calls) == 1  # one-shot: asked once, at the first hittable frame
    d0 = shot.run.decision
    np.testing.assert_allclose(oracle.calls[0].positions, d0.positions, atol=1e-12)  # the same decision
    c0, c1 = shot.run.world.contact, redo.run.world.contact
    assert c0 is not None and c1 is not None
    t0, t1 = np.asarray(shot.run.cycles.t), np.asarray(redo.run.cycles.t)
    q0, q1 = np.asarray(shot.run.cycles.cmd_q), np.asarray(redo.run.cycles.cmd_q)
    upto = t0 <= c0.t + 0.02
    n = min(upto.sum(), len(t1))
    assert np.abs(q1[:n] - q0[:n]).max() < 2e-3  # rad: the commands, cycle by cycle, up to the contact
    assert abs(c1.t - c0.t) < 3e-3
    assert np.linalg.norm(np.asarray(c1.offset_mm) - np.asarray(c0.offset_mm)) < 3.0


def test_a_chunk_acts_only_after_its_latency_and_a_bad_chunk_skips_the_shot(random_demos, monkeypatch):
    root, cfg, session = random_demos
    demos, _ = B.extract(root)
    key = tuple(int(v) for v in demos.keys[0])
    runs = {}
    for lat in (0.0, 0.12):
        oracle = _Oracle(demos.chunk[0], latency_s=lat)
        monkeypatch.setattr(S, "make_policy", lambda spec, c, o=oracle: o)
        runs[lat] = S.run_session(S.SessionConfig(shots=1, first=key[1], seed=key[0], stroke="random", spike=False,
                                                  measure_spikes=False)).shots[0]
    arrival = runs[0.0].run.decision.t + 0.03  # the frame arrives 30 ms after its exposure (the simulated D455)
    first = {}
    for lat, r in runs.items():
        t, q = np.asarray(r.run.cycles.t), np.asarray(r.run.cycles.cmd_q)
        first[lat] = t[np.abs(q - q[0]).max(1) > 1e-9][0]  # the first cycle whose command left the hold
    assert first[0.12] >= arrival + 0.12  # nothing moved before the answer was ready ...
    assert first[0.0] < arrival + 0.05  # ... while the same chunk without the latency moved at once
    bad = _Oracle(np.full((CHUNK_ROWS, 6), np.nan))
    monkeypatch.setattr(S, "make_policy", lambda spec, c: bad)
    r = S.run_session(S.SessionConfig(shots=1, first=key[1], seed=key[0], stroke="random", spike=False,
                                      measure_spikes=False)).shots[0]
    assert r.run.skip_reason is not None and r.run.skip_reason.kind == SkipKind.POLICY


@pytest.mark.parametrize("kind", ["act", "dp"])
def test_train_writes_a_carded_vision_checkpoint_that_the_controller_runs_with_images(random_demos, tmp_path, kind,
                                                                                       monkeypatch):
    """The whole path of a vision baseline: extraction with the decision frame's image, training, the
    checkpoint and its card, and a shot played with it (the live frame coded as the dataset codes it)."""
    root, cfg, _ = random_demos
    parts = iter(["train", "val"] * 50)  # a tiny set: both parts, whatever its shots' hashes
    monkeypatch.setattr(B, "split_of", lambda seed, shot: next(parts))
    base = TINY_ACT if kind == "act" else TINY_DP
    tiny = type(base)(**{**base.__dict__, "rows": CHUNK_ROWS})
    out = tmp_path / f"{kind}.npz"
    res = B.fit_and_save(root, out, kind, vision=True, epochs=2, cfg=tiny, batch=4)
    card = res["card"]
    assert card["chunk_rows"] == CHUNK_ROWS and card["latency_p90_s"] > 0 and "val" in card["figures"]
    assert (tmp_path / f"{kind}.card.json").is_file() and (tmp_path / f"{kind}.history.png").is_file()
    policy = CP.ChunkPolicy(out, predictor="system1")
    assert policy.wants_image and policy.model.config.image_size == (80, 60)
    shot = S.run_session(S.SessionConfig(shots=1, seed=cfg.seed, stroke=str(out), spike=False,
                                         measure_spikes=False)).shots[0]
    assert shot.run.decision is not None and shot.run.skip_reason is None  # it decided, with an image
    assert np.all(np.isfinite(np.asarray(shot.run.cycles.cmd_q)))
