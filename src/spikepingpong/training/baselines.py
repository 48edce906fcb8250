"""Training the baselines (`spikepingpong train act|dp DATASET [--vision]`) on IMPACT's demonstrations.

A sample is one random-perturbation demonstration, chosen by IMPACT's rule (training.impact: a struck
shot whose return the landing camera saw land on the opponent's half, labelled with the region it
landed in) and split by IMPACT's episode hash, so the baselines and IMPACT learn from the same shots:
- the inputs: the stroke decision's context, exactly as the controller gave it (the episode row's
  `decision`: the last K accepted filtered states and their mask, the joints), the region, and for a
  vision model the colour image of that frame as the dataset recorded it;
- the action: the chunk (control.chunk) of the joint commands the arm was sent from that frame's
  exposure time on, 56 rows 16 ms apart, sampled from the recorded 250 Hz `action` stream.

The decision is the shot's first (a random stroke is chosen once, at the first hittable frame, where
the arm still rests): the same point at which a chunk policy decides at deployment.

ACT: AdamW (lr 1e-4, weight decay 1e-4), batch 8, L1 + 10 KL, the state with the lowest validation L1
(z = 0) kept. Diffusion Policy: AdamW (lr 1e-4, weight decay 1e-6), batch 32, a cosine schedule after
a warm-up, DDPM's epsilon loss, the EMA weights kept at their lowest validation loss (fixed noise and
steps). The test part is scored once, through the saved file.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.chunk import CHUNK_DT_S, CHUNK_ROWS, sample_chunk
from spikepingpong.models.chunk_policy import KINDS, ChunkModel, obs_features, obs_normaliser, one_thread, save
from spikepingpong.perception.ema import HISTORY
from spikepingpong.training.fit import write_split as write_split_file
from spikepingpong.training.system2 import SPLITS, split_of

# ACT's batch is the original's (8); Diffusion Policy's 32 rather than its 256, for a few hundred
# demonstrations. The epochs fit this machine's budget (about 20 minutes a model on one core)
DEFAULT_EPOCHS = {"act": 60, "dp": 300}
# IMPACT's rule, written apart from IMPACT's file: a vision run keeps only the episodes with images
SPLIT_FILE = "baselines_split.json"
DEFAULT_BATCH = {"act": 8, "dp": 32}
# ACT: 1e-4 (LeRobot's ports train at 1e-5 for 10^5 steps; a few thousand here). Diffusion Policy: its 1e-4
# left the held-out chunk error at the mean chunk's after 300 epochs (validation still falling); 1e-3,
# chosen on the validation split, is what the shipped models were trained with
DEFAULT_LR = {"act": 1e-4, "dp": 1e-3}


@dataclass
class ChunkDemos:
    """positions, velocities (N, K, 3); mask (N, K); q (N, 6); target (N,); chunk (N, rows, 6) rad;
    pad (N, rows); image (N, h, w, 3) RGB uint8 or None; keys (N, 2); split (N,)."""

    positions: np.ndarray
    velocities: np.ndarray
    mask: np.ndarray
    q: np.ndarray
    target: np.ndarray
    chunk: np.ndarray
    pad: np.ndarray
    image: np.ndarray | None
    keys: np.ndarray
    split: np.ndarray

    def __len__(self) -> int:
        return int(self.chunk.shape[0])

    def select(self, sel: np.ndarray) -> ChunkDemos:
        parts: dict = {f: (None if getattr(self, f) is None else getattr(self, f)[sel])
                       for f in self.__dataclass_fields__}
        return ChunkDemos(**parts)

    def part(self, name: str) -> ChunkDemos:
        return self.select(self.split == name)


def _json(v) -> dict:
    return json.loads(v) if isinstance(v, str) else dict(v or {})


def _column(t, name: str) -> np.ndarray:
    v = t.column(name).to_numpy(zero_copy_only=False)
    return np.stack(v) if v.dtype == object else v


def _episode(ds, i: int, e: dict, images: bool, k: int, rows: int, dt: float) -> tuple | str:
    if e.get("policy") not in (None, "random"):
        return f"stroke policy {e.get('policy')}"
    if not e.get("hit"):
        return "no contact"
    d = _json(e.get("decision"))
    if not d:
        return "no stroke decision"
    landing = e.get("landing_measured_xy_m")
    region = None if landing is None else C.region_of(float(landing[0]), float(landing[1]))
    if region is None:
        return "the return never landed on the opponent's half"
    pos, vel = np.asarray(d["positions"], float), np.asarray(d["velocities"], float)
    count, q = int(d["count"]), np.asarray(d["q"], float)
    if pos.shape != (k, 3) or vel.shape != (k, 3) or q.shape != (6,):
        return f"a decision context of another shape ({pos.shape}; the controller keeps K = {k})"
    mask = np.arange(k) >= k - count
    finite = np.all(np.isfinite(pos[mask])) and np.all(np.isfinite(vel[mask])) and np.all(np.isfinite(q))
    if not (mask.any() and finite):
        return "non-finite context"
    t_dec = float(d["t"]) + float(e.get("launch_time_s", 0.0))  # the decision's times are from the launch
    try:
        f = ds.frames(i)
    except (OSError, ValueError) as exc:
        return f"unreadable frames ({type(exc).__name__})"
    ts, act = f.column("timestamp").to_numpy().astype(float), _column(f, "action").astype(float)
    chunk, pad = sample_chunk(ts, act, t_dec, dt, rows)
    if not np.all(np.isfinite(chunk)):
        return "non-finite commands"
    img = None
    if images:
        from spikepingpong.data.images import IMAGE_KEY, decode

        if IMAGE_KEY not in f.column_names:
            return "no images (record with 'collect --images')"
        m = ds.measurements(i)
        if m is None or e.get("decision_frame") is None:
            return "no measurements"
        arrival = float(m.column("t_arrival").to_numpy()[int(e["decision_frame"])])
        row = min(int(np.searchsorted(ts, arrival - 1e-9)), len(ts) - 1)  # the first cycle that had the frame
        img = decode(f.column(IMAGE_KEY)[row].as_py()["bytes"])
    return pos, vel, mask, q, region, chunk, pad, img


def extract(root: Path | str, images: bool = False, k: int = HISTORY, rows: int = CHUNK_ROWS,
            dt: float = CHUNK_DT_S, progress=None) -> tuple[ChunkDemos, dict]:
    """The chunk demonstrations of a dataset recorded by 'collect --stroke random', and why the other
    episodes gave none."""
    from spikepingpong.data.dataset import EpisodeDataset

    ds = EpisodeDataset(root)
    episodes = ds.episode_rows()
    out: dict[str, list] = {f: [] for f in ("pos", "vel", "mask", "q", "target", "chunk", "pad", "img", "keys")}
    skipped: dict[str, int] = {}
    predictors: set[str] = set()
    for i, e in enumerate(episodes):
        got = _episode(ds, i, e, images, k, rows, dt)
        if progress is not None:
            progress(i + 1, len(episodes))
        if isinstance(got, str):
            skipped[got] = skipped.get(got, 0) + 1
            continue
        for f, v in zip(("pos", "vel", "mask", "q", "target", "chunk", "pad", "img"), got, strict=True):
            out[f].append(v)
        out["keys"].append((int(e.get("session_seed", 0)), int(e["shot"])))
        predictors.add(str(e.get("predictor") or "system1"))
    if not out["chunk"]:
        raise ValueError(f"{root}: no demonstrations ({skipped}); record some with 'spikepingpong collect --stroke "
                         "random" + (" --images'" if images else "'"))
    if len(predictors) > 1:
        raise ValueError(f"{root}: episodes recorded with different hit predictors {sorted(predictors)}: use one "
                         "dataset per predictor")
    keys = np.array(out["keys"], np.int64)
    demos = ChunkDemos(np.array(out["pos"]), np.array(out["vel"]), np.array(out["mask"], bool), np.array(out["q"]),
                       np.array(out["target"]).astype(str), np.array(out["chunk"]), np.array(out["pad"], bool),
                       np.stack(out["img"]) if images else None, keys,
                       np.array([split_of(int(a), int(b)) for a, b in keys]))
    return demos, {"skipped": skipped, "predictor": predictors.pop()}


def normaliser(d: ChunkDemos, kind: str) -> dict[str, np.ndarray]:
    """The inputs' (IMPACT's rule), the chunk's (ACT: mean and std per joint; DP: min and max per joint,
    to [-1, 1]) and the images' (per channel, 0..1) from the training part."""
    norm = obs_normaliser(d.positions, d.velocities, d.mask, d.q)
    a = d.chunk[~d.pad]
    if kind == "act":
        norm.update(a_mean=a.mean(0), a_std=np.maximum(a.std(0), 1e-4))
    else:
        lo, hi = a.min(0), a.max(0)
        span = np.maximum(hi - lo, 1e-4)
        norm.update(a_min=lo - 0.02 * span, a_max=hi + 0.02 * span)  # a margin: test strokes may reach past train's
    if d.image is not None:
        x = d.image.reshape(-1, 3).astype(np.float64) / 255.0
        norm.update(img_mean=x.mean(0), img_std=np.maximum(x.std(0), 1e-3))
    return norm


def _scaled_chunk(d: ChunkDemos, norm: dict, kind: str) -> np.ndarray:
    if kind == "act":
        return (d.chunk - norm["a_mean"]) / norm["a_std"]
    return 2 * (d.chunk - norm["a_min"]) / (norm["a_max"] - norm["a_min"]) - 1


def _tensors(d: ChunkDemos, norm: dict, kind: str) -> dict:
    import torch

    xp, xv, m, xq, xg = obs_features(d.positions, d.velocities, d.mask, d.q, d.target, norm)
    out = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in
           (("xp", xp), ("xv", xv), ("m", m), ("xq", xq), ("xg", xg), ("y", _scaled_chunk(d, norm, kind)))}
    out["pad"] = torch.as_tensor(d.pad)
    if d.image is not None:
        out["image"] = torch.as_tensor(d.image)  # uint8, normalised per batch (memory)
        out["img_mean"] = torch.as_tensor(norm["img_mean"], dtype=torch.float32)
        out["img_std"] = torch.as_tensor(norm["img_std"], dtype=torch.float32)
    return out


def _batch(t: dict, j):
    img = None
    if "image" in t:
        img = ((t["image"][j].float() / 255.0 - t["img_mean"]) / t["img_std"]).permute(0, 3, 1, 2)
    return t["xp"][j], t["xv"][j], t["m"][j], t["xq"][j], t["xg"][j], img, t["y"][j], t["pad"][j]


def _act_val(net, t: dict) -> float:
    import torch

    net.eval()
    total, n = 0.0, 0.0
    with torch.no_grad():
        for i in range(0, len(t["y"]), 64):
            j = torch.arange(i, min(i + 64, len(t["y"])))
            xp, xv, m, xq, xg, img, y, pad = _batch(t, j)
            pred, _ = net(xp, xv, m, xq, xg, img)
            keep = (~pad).float()[..., None]
            total += float(((pred - y).abs() * keep).sum())
            n += float(keep.sum()) * 6
    return total / max(n, 1.0)


def _minibatches(t: dict, n: int, batch: int, gen):
    """(indices, _batch(...)) of one epoch's minibatches, in a seeded random order."""
    import torch

    order = torch.randperm(n, generator=gen)
    for i in range(0, n, batch):
        j = order[i:i + batch]
        yield j, _batch(t, j)


def _end_epoch(hist: dict, key: str, best: tuple, net, epoch: int, tl: float, vl: float, progress) -> tuple:
    """Record the epoch's losses; (validation loss, weights, epoch) of the best epoch so far."""
    hist["train_loss"].append(tl)
    hist[key].append(vl)
    if vl < best[0]:
        best = (vl, {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}, epoch)
    if progress is not None:
        progress(epoch, tl, vl)
    return best


def _kept(best: tuple, hist: dict) -> dict:
    hist["best_epoch"] = best[2]
    if best[1] is None:
        raise ValueError("training never reached a finite validation loss (diverged): try a lower learning rate")
    return best[1]


def train_act(demos: ChunkDemos, cfg, epochs: int, batch: int = 8, lr: float = 1e-4, seed: int = 0, progress=None):
    with one_thread():
        return _train_act(demos, cfg, epochs, batch, lr, seed, progress)


def _train_act(demos: ChunkDemos, cfg, epochs: int, batch: int, lr: float, seed: int, progress):
    import torch

    from spikepingpong.models.act import ActNet, loss

    tr, va = demos.part("train"), demos.part("val")
    norm = normaliser(tr, "act")
    torch.manual_seed(seed)
    net = ActNet(cfg, with_vae=True)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    ttr, tva = _tensors(tr, norm, "act"), _tensors(va, norm, "act")
    gen = torch.Generator().manual_seed(seed)
    hist: dict = {"train_loss": [], "val_l1": []}
    best: tuple[float, dict | None, int] = (np.inf, None, -1)
    for epoch in range(epochs):
        net.train()
        total = 0.0
        for j, (xp, xv, m, xq, xg, img, y, pad) in _minibatches(ttr, len(tr), batch, gen):
            opt.zero_grad()
            lv = loss(net, xp, xv, m, xq, xg, img, y, pad)
            lv.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            total += float(lv.detach()) * len(j)
        sched.step()
        best = _end_epoch(hist, "val_l1", best, net, epoch, total / len(tr), _act_val(net, tva), progress)
    return _kept(best, hist), norm, hist


def _dp_val(net, t: dict, alpha_bar, seed: int) -> float:
    """DDPM's epsilon loss on the validation part for fixed noise and steps (comparable across epochs)."""
    import torch

    from spikepingpong.models.diffusion import add_noise

    g = torch.Generator().manual_seed(seed + 1)
    n = len(t["y"])
    eps = torch.randn(n, *t["y"].shape[1:], generator=g)
    steps = torch.randint(0, len(alpha_bar), (n,), generator=g)
    net.eval()
    with torch.no_grad():
        j = torch.arange(n)
        xp, xv, m, xq, xg, img, y, pad = _batch(t, j)
        pred = net(add_noise(y, eps, steps, alpha_bar), steps, net.obs(xp, xv, m, xq, xg, img))
        keep = (~pad).float()[..., None]  # as the training loss: the padded rows are not scored
        return float((((pred - eps) ** 2) * keep).sum() / (keep.sum() * 6).clamp(min=1.0))


def train_dp(demos: ChunkDemos, cfg, epochs: int, batch: int = 32, lr: float = 1e-4, seed: int = 0,
             progress=None, warmup: int = 100):
    with one_thread():
        return _train_dp(demos, cfg, epochs, batch, lr, seed, progress, warmup)


def _train_dp(demos: ChunkDemos, cfg, epochs: int, batch: int, lr: float, seed: int, progress, warmup: int):
    import copy

    import torch

    from spikepingpong.models.diffusion import DpNet, add_noise, ema_decay, squared_cosine_alpha_bar

    tr, va = demos.part("train"), demos.part("val")
    norm = normaliser(tr, "dp")
    torch.manual_seed(seed)
    net = DpNet(cfg)
    ema = copy.deepcopy(net).eval()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-6)
    per_epoch = (len(tr) + batch - 1) // batch
    total_steps = max(per_epoch * epochs, 1)

    def lr_at(step: int) -> float:  # linear warm-up, then cosine to zero (Diffusion Policy's schedule)
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + np.cos(np.pi * (step - warmup) / max(total_steps - warmup, 1)))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_at)
    alpha_bar = torch.as_tensor(squared_cosine_alpha_bar(cfg.train_steps), dtype=torch.float32)
    ttr, tva = _tensors(tr, norm, "dp"), _tensors(va, norm, "dp")
    gen = torch.Generator().manual_seed(seed)
    hist: dict = {"train_loss": [], "val_loss": []}
    best: tuple[float, dict | None, int] = (np.inf, None, -1)
    step = 0
    for epoch in range(epochs):
        net.train()
        total = 0.0
        for j, (xp, xv, m, xq, xg, img, y, pad) in _minibatches(ttr, len(tr), batch, gen):
            eps = torch.randn(y.shape, generator=gen)
            t = torch.randint(0, cfg.train_steps, (len(j),), generator=gen)
            pred = net(add_noise(y, eps, t, alpha_bar), t, net.obs(xp, xv, m, xq, xg, img))
            keep = (~pad).float()[..., None]
            lv = (((pred - eps) ** 2) * keep).sum() / (keep.sum() * 6).clamp(min=1.0)
            opt.zero_grad()
            lv.backward()
            opt.step()
            sched.step()
            decay = ema_decay(step)
            with torch.no_grad():
                for pe, pn in zip(ema.parameters(), net.parameters(), strict=True):
                    pe.mul_(decay).add_(pn.detach(), alpha=1 - decay)
                for be, bn in zip(ema.buffers(), net.buffers(), strict=True):
                    be.copy_(bn)
            step += 1
            total += float(lv.detach()) * len(j)
        best = _end_epoch(hist, "val_loss", best, ema, epoch, total / len(tr), _dp_val(ema, tva, alpha_bar, seed),
                          progress)
    return _kept(best, hist), norm, hist


def held_out(model: ChunkModel, d: ChunkDemos, mean_chunk: np.ndarray, seed: int = 0) -> dict:
    """The chunk's error on a part, through the saved model: MAE (deg) over the real rows, beside the
    training part's mean chunk's, and the timing of one decision."""
    import torch

    g = torch.Generator().manual_seed(seed)
    pred = np.concatenate([model.predict_batch(d.positions[i:i + 64], d.velocities[i:i + 64], d.mask[i:i + 64],
                                               d.q[i:i + 64], d.target[i:i + 64],
                                               None if d.image is None else d.image[i:i + 64], g)
                           for i in range(0, len(d), 64)])
    keep = ~d.pad
    err = np.degrees(np.abs(pred - d.chunk)[keep])
    base = np.degrees(np.abs(mean_chunk[None] - d.chunk)[keep])
    return {"mae_deg": err.mean(0).tolist(), "mae_deg_all": float(err.mean()),
            "mae_deg_mean_chunk": float(base.mean()), "n": len(d)}


def measure_latency(model: ChunkModel, d: ChunkDemos, calls: int = 60) -> dict:
    """p50 / p90 / p99 s of one decision as the controller makes it (ChunkPolicy: for a vision model the
    640 x 480 frame downscaled and JPEG-coded first), batch 1, one thread, after a warm-up."""
    from types import SimpleNamespace

    import cv2

    from spikepingpong.models.chunk_policy import ChunkPolicy

    policy = ChunkPolicy(model)
    dt = []
    for i in range(calls + 5):
        j = i % len(d)
        frame = None
        if d.image is not None:  # the recorded image back at the camera's size, in its BGR order
            frame = cv2.resize(np.ascontiguousarray(d.image[j][:, :, ::-1]), (640, 480))
        # what the policy reads of the controller's StrokeContext (training does not import the runtime)
        ctx = SimpleNamespace(positions=d.positions[j], velocities=d.velocities[j], mask=d.mask[j],
                              count=int(d.mask[j].sum()), q=d.q[j], target=str(d.target[j]), image=frame)
        t0 = time.perf_counter()
        policy(ctx)
        if i >= 5:
            dt.append(time.perf_counter() - t0)
    a = np.asarray(dt)
    return {f"p{p}_s": float(np.percentile(a, p)) for p in (50, 90, 99)}


def default_config(kind: str, vision: bool, predictor: str, image_size=(160, 120)):
    from spikepingpong.models.chunk_policy import config_for

    return replace(config_for(kind, {}), vision=vision, predictor=predictor, image_size=tuple(image_size))


def plot_history(history: dict, kind: str, path: Path | str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spikepingpong.atomic import atomic_save_figure

    key = "val_l1" if kind == "act" else "val_loss"
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(history["train_loss"], label="train loss")
    ax.plot(history[key], ls="--", label=f"validation ({'L1, z = 0' if kind == 'act' else 'epsilon MSE, EMA'})")
    ax.axvline(history["best_epoch"], color="k", lw=0.8, label=f"kept: epoch {history['best_epoch']}")
    ax.set(yscale="log", xlabel="epoch", title=f"{'ACT' if kind == 'act' else 'Diffusion Policy'} training")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def fit_and_save(dataset: Path | str, out: Path | str, kind: str, vision: bool = False, epochs: int | None = None,
                 seed: int = 0, cfg=None, progress=None, extract_progress=None, batch: int | None = None,
                 lr: float | None = None) -> dict:
    """Extract, split (IMPACT's hash, meta/baselines_split.json), train, save with a model card, score the
    validation and test parts through the saved file and measure one decision's latency."""

    from spikepingpong.atomic import atomic_write_json, json_safe
    from spikepingpong.version import code_version

    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    demos, info = extract(dataset, images=vision, progress=extract_progress)
    if not ((demos.split == "train").any() and (demos.split == "val").any()):
        raise ValueError(f"{dataset}: too few demonstrations to train ({int((demos.split == 'train').sum())} in "
                         f"train, {int((demos.split == 'val').sum())} in validation; need at least one in each)")
    write_split_file(dataset, SPLIT_FILE, demos.keys, demos.split)
    size = tuple(demos.image.shape[2:0:-1]) if demos.image is not None else (160, 120)
    cfg = cfg or default_config(kind, vision, info["predictor"], size)
    cfg = replace(cfg, vision=vision, predictor=info["predictor"], image_size=size)
    epochs = epochs or DEFAULT_EPOCHS[kind]
    batch = batch or DEFAULT_BATCH[kind]
    lr = lr or DEFAULT_LR[kind]
    t0 = time.perf_counter()
    if kind == "act":
        state, norm, hist = train_act(demos, cfg, epochs, batch=batch, lr=lr, seed=seed, progress=progress)
    else:
        state, norm, hist = train_dp(demos, cfg, epochs, batch=batch, lr=lr, seed=seed, progress=progress)
    train_s = time.perf_counter() - t0
    name = ("ACT" if kind == "act" else "Diffusion Policy") + (" with vision" if vision else " (state only)")
    counts = {p: int((demos.split == p).sum()) for p in SPLITS}
    card = {"model": name, "data": Path(dataset).resolve().name, "teacher": "random",
            "predictor": info["predictor"], "chunk_dt_s": CHUNK_DT_S, "chunk_rows": cfg.rows,
            "inputs": "the first decision's K = 10 filtered states and mask, the 6 joints, the region (one-hot)"
                      + (f", the decision frame's colour image ({size[0]}x{size[1]}, JPEG as recorded; encoder "
                         "trained from scratch, no pretrained backbone)" if vision else ""),
            "labels": f"the recorded joint commands from the decision frame's exposure, {cfg.rows} rows "
                      f"{CHUNK_DT_S * 1000:.0f} ms apart; demonstrations whose return landed on the opponent's "
                      "half, labelled by that region",
            "split": {"rule": "episode hash 70/15/15 (IMPACT's)", "counts": counts, "file": SPLIT_FILE},
            "by_region": {t: int((demos.target == t).sum()) for t in C.TARGET_NAMES},
            "seed": seed, "epochs": epochs, "batch": batch, "best_epoch": hist["best_epoch"],
            "optimiser": f"AdamW {lr:g} (wd 1e-4), cosine" if kind == "act" else
                         f"AdamW {lr:g} (wd 1e-6), warm-up + cosine, EMA (power 0.75)",
            "params": int(sum(np.asarray(v).size for k, v in state.items() if not k.startswith("vae_"))),
            "train_seconds": round(train_s, 1), "code_version": code_version(),
            "skipped_episodes": info["skipped"], "session_seeds": sorted({int(a) for a in demos.keys[:, 0]})}
    save(out, kind, cfg, state, norm, card)
    model = ChunkModel(out)
    mean_chunk = demos.part("train").chunk.mean(0)
    card["figures"] = {p: held_out(model, demos.part(p), mean_chunk, seed) for p in ("val", "test")
                       if (demos.split == p).any()}
    lat = measure_latency(model, demos.part("val") if (demos.split == "val").any() else demos)
    card.update(latency_p50_s=lat["p50_s"], latency_p90_s=lat["p90_s"], latency_p99_s=lat["p99_s"])
    save(out, kind, cfg, state, norm, card)
    atomic_write_json(Path(out).with_suffix(".card.json"), json_safe(card))
    plot_history(hist, kind, Path(out).with_suffix(".history.png"))
    return {"card": card, "history": hist, "out": str(out)}
