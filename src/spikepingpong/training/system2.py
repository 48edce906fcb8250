"""Training System 2 (`spikepingpong train system2`) on a dataset recorded by `collect`.

A sample is one labelled contact: what the controller saw at its last plan before the contact (the
last K accepted filtered states, their mask and the hit predictor's point, read back from the episode's
measurements exactly as `StrokeContext` gave them) and the label, the contact offset the spike camera
measured (not the simulator's truth, which is read only to report the labels' own error). With
`timing` (the default), a third label: the hit time's correction dt (ms), when the RGB-D track itself
shows the ball crossing the hitting plane (`training.rnn.measured_crossing`: the incoming leg, before
the contact, so it does not depend on where the paddle was) minus the time the plan's prediction gave.

Split by episode (session seed and shot number, hashed): 70 % train, 15 % validation, 15 % test. The
hash never changes, so an episode stays in its part as a dataset grows; the split is written beside
the dataset (meta/system2_split.json). Training uses the train part, chooses the epoch on validation
and reports the test part once, at the end.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from spikepingpong.perception.checkpoint import write_npz
from spikepingpong.perception.ema import HISTORY, context_rows
from spikepingpong.perception.system2 import FORMAT, FORMAT_VERSION, NORM_KEYS, System2Config, config_dict
from spikepingpong.training.fit import fit
from spikepingpong.training.fit import write_split as write_split_file

SPLITS = ("train", "val", "test")


def split_of(session_seed: int, shot: int) -> str:
    """The fixed part of episode (session_seed, shot): a hash, 70 / 15 / 15."""
    h = int.from_bytes(hashlib.sha256(f"{int(session_seed)}:{int(shot)}".encode()).digest()[:8], "little") % 100
    return "train" if h < 70 else "val" if h < 85 else "test"


@dataclass
class Samples:
    """Labelled contacts. positions, velocities (N, K, 3); mask (N, K); hit (N, 3); label, truth (N, 2) mm,
    or (N, 3) with the hit time's correction dt (ms) last; keys (N, 2) (session seed, shot); split (N,) str."""

    positions: np.ndarray
    velocities: np.ndarray
    mask: np.ndarray
    hit: np.ndarray
    label: np.ndarray
    truth: np.ndarray
    keys: np.ndarray
    split: np.ndarray

    def __len__(self) -> int:
        return int(self.label.shape[0])

    def part(self, name: str) -> Samples:
        sel = self.split == name
        return Samples(*(getattr(self, f)[sel] for f in self.__dataclass_fields__))

    def take(self, n: int) -> Samples:
        return Samples(*(getattr(self, f)[:n] for f in self.__dataclass_fields__))


def context_at(meas, frame: int, k: int = HISTORY, stride: int = 1
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(positions (K, 3), velocities (K, 3), mask (K,), hit (3,)) as the controller had them at `frame`:
    the last K accepted filtered states up to it (`stride` > 1: every stride-th back from the newest,
    `perception.ema.context_rows`), oldest first, zeros in front where fewer exist."""
    acc = np.flatnonzero(np.asarray(meas["accepted"][: frame + 1], bool))
    acc = acc[context_rows(acc.size, k, stride)]
    pos, vel = np.zeros((k, 3)), np.zeros((k, 3))
    n = acc.size
    if n:
        pos[k - n:] = np.asarray(meas["p_filtered"])[acc]
        vel[k - n:] = np.asarray(meas["v_filtered"])[acc]
    mask = np.arange(k) >= k - n
    return pos, vel, mask, np.asarray(meas["hit_point"][frame], float)


def _json(v) -> dict:
    return json.loads(v) if isinstance(v, str) else dict(v or {})


def _episode_sample(ds, i: int, e: dict, k: int, plans: str = "last", timing: bool = False) -> list[tuple] | str:
    """[(pos, vel, mask, hit, label, truth)] of episode i, or why it has none. plans "last": the context
    of the last plan (the one the contact answers); "all": every plan's context, each labelled with
    the offset from its own predicted point (the last one's, moved by the predicted point's change
    projected on the face), since System 2 is asked at every plan. timing: each label and truth gains
    the hit time's correction, the measured (and the true) crossing's time less that plan's predicted
    time, ms."""
    from spikepingpong.control.kinematics import RobotMount
    from spikepingpong.control.strike import DEFAULT_STROKE_DEG, stroke_orientation

    spike, truth = _json(e.get("spike")), _json(e.get("truth"))
    if not e.get("hit"):
        return "no contact"
    stroke = e.get("stroke_deg")
    if stroke is None or not np.allclose(np.asarray(stroke, dtype=float), DEFAULT_STROKE_DEG, atol=1e-6):
        return "another stroke than the fixed one (D is in the fixed stroke's face frame)"
    if not spike.get("ok") or spike.get("measured_mm") is None:
        return "no spike label"
    try:
        m = ds.measurements(i)
    except (OSError, ValueError):  # a file the index names but that cannot be read (arrow's errors are these)
        return "unreadable measurements"
    if m is None:
        return "no measurements"
    meas: dict[str, np.ndarray] = {}
    columns = ("accepted", "p_filtered", "v_filtered", "hit_point", "new_plan", "correction_mm")
    for c in columns + (("t_exposure", "p_measured", "hit_time") if timing else ()):
        if c not in m.column_names:
            return f"measurements without '{c}' (recorded by an older version)"
        v = m.column(c).to_numpy(zero_copy_only=False)
        meas[c] = np.stack(v) if v.dtype == object else v
    plan_frames = np.flatnonzero(meas["new_plan"])
    if plan_frames.size == 0:
        return "no plan"
    last = int(plan_frames[-1])
    # the plan aimed at hit + R c (c: the correction that ran, zero without System 2) and put the paddle's
    # centre a further R s off it where that aim was out of reach (s: `reach_shift_mm`; datasets recorded
    # before the column have none, and their controller never moved the paddle off the aim); the ball met
    # the face at the measured offset from the centre, so the offset from the uncorrected point is c + s + it
    applied = np.nan_to_num(np.asarray(meas["correction_mm"][last], dtype=float))
    if "reach_shift_mm" in m.column_names:
        v = m.column("reach_shift_mm").to_numpy(zero_copy_only=False)
        applied = applied + np.nan_to_num(np.asarray((np.stack(v) if v.dtype == object else v)[last], dtype=float))
    label = np.asarray(spike["measured_mm"], dtype=float) + applied
    tr = truth.get("contact_offset_mm")
    truth_mm = np.asarray(tr, dtype=float) + applied if tr is not None else np.full(2, np.nan)
    face = stroke_orientation(DEFAULT_STROKE_DEG, RobotMount())[:, :2]
    hit_last = np.asarray(meas["hit_point"][last], dtype=float)
    t_cross = t_true = np.nan
    if timing:
        from spikepingpong.training.rnn import measured_crossing

        cross = measured_crossing(np.asarray(meas["t_exposure"], float), np.asarray(meas["p_measured"], float))
        if cross is None:
            return "no measured crossing of the hitting plane (the hit time's label)"
        t_cross = cross[1]
        if truth.get("crossing_time_s") is not None:
            t_true = float(truth["crossing_time_s"])
    out = []
    for f in (plan_frames if plans == "all" else [last]):
        pos, vel, mask, hit = context_at(meas, int(f), k)
        if not (np.all(np.isfinite(pos[mask])) and np.all(np.isfinite(hit))):
            continue
        shift = 1000.0 * face.T @ (hit_last - hit)  # zero for the last plan itself
        lab, tru = label + shift, truth_mm + shift
        if timing:
            t_pred = float(meas["hit_time"][f])
            if not np.isfinite(t_pred):
                continue
            lab, tru = np.r_[lab, 1000.0 * (t_cross - t_pred)], np.r_[tru, 1000.0 * (t_true - t_pred)]
        out.append((pos, vel, mask, hit, lab, tru))
    return out if out else "non-finite context"


def extract(root: Path | str, k: int = HISTORY, plans: str = "last", timing: bool = False) -> tuple[Samples, dict]:
    """The labelled contacts of a dataset, and a dict: why the other episodes gave none (counts) and,
    under "predictor", the hit predictor the episodes ran (one per dataset), and under "recorded_with" the
    spike triggers and code versions of the labelled episodes (all of them, whatever --max-train keeps;
    None where a dataset predates the column)."""
    from spikepingpong.data.dataset import EpisodeDataset

    ds = EpisodeDataset(root)
    fields = ("positions", "velocities", "mask", "hit", "label", "truth")
    rows: dict[str, list] = {f: [] for f in (*fields, "keys", "split")}
    skipped: dict = {}
    predictors: set[str] = set()
    provenance: dict[str, set] = {}
    for i, e in enumerate(ds.episode_rows()):
        got = _episode_sample(ds, i, e, k, plans, timing)
        if isinstance(got, str):
            skipped[got] = skipped.get(got, 0) + 1
            continue
        seed, shot = int(e.get("session_seed", 0)), int(e["shot"])
        for sample in got:
            for f, v in zip(fields, sample, strict=True):
                rows[f].append(v)
            rows["keys"].append((seed, shot))
            rows["split"].append(split_of(seed, shot))
        predictors.add(str(e.get("predictor") or "system1"))  # datasets before the column: System 1
        for col in ("spike_trigger", "code_version"):  # the labels' provenance (None: recorded before the column)
            provenance.setdefault(col, set()).add(e.get(col))
    if not rows["label"]:
        raise ValueError(f"{root}: no labelled contacts ({skipped}); record some with 'spikepingpong collect' "
                         "(the spike camera on)")
    if len(predictors) > 1:
        raise ValueError(f"{root}: episodes recorded with different hit predictors {sorted(predictors)}; "
                         "System 2 corrects one predictor: use one dataset per predictor")
    skipped["predictor"] = predictors.pop()
    skipped["recorded_with"] = {f"{col}s": sorted(v, key=str) for col, v in provenance.items()}
    arr = {f: np.array(v) for f, v in rows.items()}
    return Samples(arr["positions"].astype(float), arr["velocities"].astype(float), arr["mask"].astype(bool),
                   arr["hit"].astype(float), arr["label"].astype(float), arr["truth"].astype(float),
                   arr["keys"].astype(np.int64), arr["split"].astype(str)), skipped


def normaliser(s: Samples) -> dict[str, np.ndarray]:
    """The paper's normalisation from the training samples: positions and the hit point to [0, 1] by
    their range, velocities and the label standard-scaled."""
    p = s.positions[s.mask]
    v = s.velocities[s.mask]
    span = lambda a: np.maximum(a.max(0) - a.min(0), 1e-6)  # noqa: E731
    return {"p_min": p.min(0), "p_span": span(p), "v_mean": v.mean(0), "v_std": np.maximum(v.std(0), 1e-6),
            "h_min": s.hit.min(0), "h_span": span(s.hit), "y_mean": s.label.mean(0),
            "y_std": np.maximum(s.label.std(0), 1e-6)}


def build_net(cfg: System2Config):
    """The torch module mirroring `perception.system2.forward` (same names, same operations)."""
    import torch
    from torch import nn

    k, d = cfg.k, cfg.d_model

    def mlp(n_in: int) -> nn.Sequential:
        return nn.Sequential(nn.Linear(n_in, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout), nn.Linear(cfg.hidden, d))

    class Layer(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.qkv, self.out = nn.Linear(d, 3 * d), nn.Linear(d, d)
            self.ff1, self.ff2 = nn.Linear(d, cfg.ff), nn.Linear(cfg.ff, d)
            self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
            self.drop = nn.Dropout(cfg.dropout)

        def forward(self, x):
            b, t, _ = x.shape
            nh, dh = cfg.heads, d // cfg.heads
            q, kk, v = (a.reshape(b, t, nh, dh).transpose(1, 2) for a in self.qkv(x).split(d, dim=-1))
            att = torch.softmax(q @ kk.transpose(-1, -2) / dh**0.5, dim=-1)
            o = self.out((self.drop(att) @ v).transpose(1, 2).reshape(b, t, d))
            x = self.norm1(x + self.drop(o))
            f = self.ff2(self.drop(torch.relu(self.ff1(x))))
            return self.norm2(x + self.drop(f))

    class System2Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.enc_p, self.enc_v, self.enc_h = mlp(4 * k), mlp(4 * k), mlp(3)
            self.type_embedding = nn.Parameter(torch.zeros(3, d))
            nn.init.normal_(self.type_embedding, std=0.1)
            self.layers = nn.ModuleList(Layer() for _ in range(cfg.layers))
            self.head = nn.Sequential(nn.Linear(d, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout),
                                      nn.Linear(cfg.hidden, cfg.n_out))

        def forward(self, xp, xv, xh):
            x = torch.stack([self.enc_p(xp), self.enc_v(xv), self.enc_h(xh)], dim=1) + self.type_embedding
            for layer in self.layers:
                x = layer(x)
            return self.head(x.mean(dim=1))

    return System2Net()


def _inputs(s: Samples, norm: dict[str, np.ndarray]):
    import torch

    from spikepingpong.perception.system2 import features

    xp, xv, xh = features(s.positions, s.velocities, s.mask, s.hit, norm)
    y = (s.label - norm["y_mean"]) / norm["y_std"]
    return tuple(torch.as_tensor(a, dtype=torch.float32) for a in (xp, xv, xh, y))


def errors_ms(pred: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """The hit time's error (the third column): MAE, RMSE and the median |error|, ms."""
    e = np.abs(np.asarray(pred, float)[:, 2] - np.asarray(target, float)[:, 2])
    return {"mae_ms": float(e.mean()), "rmse_ms": float(np.sqrt((e**2).mean())), "median_ms": float(np.median(e)),
            "n": int(len(e))}


def errors_mm(pred: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """MAE and RMSE per axis and overall (the Euclidean offset), mm (the first two columns)."""
    e = pred - target
    dist = np.hypot(e[:, 0], e[:, 1])
    return {"mae_mm": float(dist.mean()), "rmse_mm": float(np.sqrt((dist**2).mean())),
            "mae_lateral_mm": float(np.abs(e[:, 0]).mean()), "mae_vertical_mm": float(np.abs(e[:, 1]).mean()),
            "rmse_lateral_mm": float(np.sqrt((e[:, 0] ** 2).mean())),
            "rmse_vertical_mm": float(np.sqrt((e[:, 1] ** 2).mean())), "n": int(len(e))}


def train(samples: Samples, cfg: System2Config | None = None, epochs: int = 200, batch: int = 32, lr: float = 1e-3,
          seed: int = 0, progress=None) -> tuple[dict[str, np.ndarray], dict]:
    """Train on the train part, keep the epoch with the lowest validation loss; (weights + normalisers
    as NumPy arrays, history). Adam, cosine annealing over `epochs`, MSE on the standard-scaled label."""
    import torch

    cfg = cfg or System2Config()
    torch.manual_seed(seed)
    tr, va = samples.part("train"), samples.part("val")
    if len(tr) < 2 or len(va) < 1:
        raise ValueError(f"too few labelled contacts to train: {len(tr)} in train, {len(va)} in validation "
                         "(need at least 2 and 1)")
    norm = normaliser(tr)
    net = build_net(cfg)
    xp, xv, xh, y = _inputs(tr, norm)
    vp, vv, vh, vy = _inputs(va, norm)
    if y.shape[1] != cfg.n_out:
        raise ValueError(f"labels of {y.shape[1]} columns for a model of {cfg.n_out} outputs ({cfg.output!r})")
    val_mae: list[float] = []
    val_dt: list[float] = []

    def on_epoch(epoch: int, tl: float, vl: float, pv: np.ndarray) -> None:
        pred = pv * norm["y_std"] + norm["y_mean"]
        val_mae.append(errors_mm(pred, va.label)["mae_mm"])
        if cfg.timing:
            val_dt.append(errors_ms(pred, va.label)["mae_ms"])
        if progress is not None:
            progress(epoch, tl, vl, val_mae[-1])

    state, history = fit(net, (xp, xv, xh), y, (vp, vv, vh), vy, epochs, batch, lr, seed, on_epoch)
    history["val_mae_mm"] = val_mae
    if cfg.timing:
        history["val_dt_mae_ms"] = val_dt
    weights = dict(state)
    weights.update({"norm." + k: np.asarray(norm[k], float) for k in NORM_KEYS})
    return weights, history


def save(path: Path | str, weights: dict[str, np.ndarray], cfg: System2Config, card: dict) -> None:
    """Write the checkpoint (.npz: weights, normalisers, config and model card) atomically."""
    write_npz(path, {"format": FORMAT, "format_version": FORMAT_VERSION, "config": config_dict(cfg), "card": card},
              weights)


def write_split(root: Path | str, s: Samples) -> Path:
    """meta/system2_split.json beside the dataset: the rule and every labelled episode's part."""
    return write_split_file(root, "system2_split.json", s.keys, s.split)


def plot_history(history: dict, path: Path | str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spikepingpong.atomic import atomic_save_figure

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(history["train_loss"], label="train")
    ax[0].plot(history["val_loss"], label="validation")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("epoch")
    ax[0].set_ylabel("MSE (standard-scaled labels)")
    ax[0].legend()
    ax[1].plot(history["val_mae_mm"], color="tab:orange", label="offset (mm)")
    ax[1].axvline(history["best_epoch"], color="0.5", ls=":", label="kept")
    ax[1].set_xlabel("epoch")
    ax[1].set_ylabel("validation MAE (mm)")
    if history.get("val_dt_mae_ms"):
        ax[1].plot(history["val_dt_mae_ms"], color="tab:green", label="hit time (ms)")
        ax[1].set_ylabel("validation MAE (mm; ms)")
    ax[1].legend()
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def fit_and_save(dataset: Path | str, out: Path | str, epochs: int = 200, seed: int = 0,
                 cfg: System2Config | None = None, progress=None, max_train: int | None = None,
                 plans: str = "last", timing: bool = True) -> dict:
    """Extract, split, train, save the checkpoint with its model card, and score it (through the saved
    file, as deployment loads it) on the validation and test parts. max_train: use only the first n
    training contacts (the learning curve). timing: also learn the hit time's correction (the model's
    third output)."""
    from spikepingpong.perception.system2 import System2Model
    from spikepingpong.version import code_version

    samples, info = extract(dataset, plans=plans, timing=timing)
    predictor = str(info.pop("predictor"))
    recorded_with = info.pop("recorded_with")
    split_path = write_split(dataset, samples)
    if max_train is not None:
        samples = _subset(samples, max_train)
    cfg = replace(cfg or System2Config(), predictor=predictor,
                  output="paddle_face_mm+dt_ms" if timing else "paddle_face_mm")
    weights, history = train(samples, cfg, epochs=epochs, seed=seed, progress=progress)
    counts = {p: int((samples.split == p).sum()) for p in SPLITS}
    contacts = {p: len({tuple(k) for k in samples.keys[samples.split == p]}) for p in SPLITS}
    card = {"model": "System 2 (MLP encoders + Transformer encoder), the paper's Fast-Slow calibrator",
            "data": str(Path(dataset).resolve().name),
            "labels": "spike-measured contact offsets (mm, paddle face)" + (
                "; the hit time's correction (ms): the RGB-D track's own crossing of the hitting plane less the "
                "plan's predicted time" if timing else ""),
            "predictor": predictor, "split": {"rule": "episode hash 70/15/15", "counts": counts, "contacts": contacts,
                                              "file": str(split_path.name)},
            "seed": seed, "epochs": epochs, "best_epoch": history["best_epoch"],
            "optimiser": "Adam 1e-3, cosine annealing, batch 32",
            "code_version": code_version(), "skipped_episodes": info, "plans": plans,
            "session_seeds": sorted({int(a) for a in samples.keys[:, 0]}), "max_train": max_train,
            "recorded_with": recorded_with}
    save(out, weights, cfg, card)
    model = System2Model(out)
    figures: dict[str, dict] = {}
    for part in ("val", "test"):
        s = samples.part(part)
        if len(s):
            pred = model.predict(s.positions, s.velocities, s.mask, s.hit)
            figures[part] = {"system2": errors_mm(pred, s.label),
                             "uncorrected": errors_mm(np.zeros_like(s.label), s.label)}
            ok = np.all(np.isfinite(s.truth), axis=1)
            if ok.any():
                figures[part]["label_error_vs_truth"] = errors_mm(s.label[ok], s.truth[ok])
            if timing:
                timed: dict[str, dict[str, float]] = {"system2": errors_ms(pred, s.label),
                                                      "uncorrected": errors_ms(np.zeros_like(s.label), s.label)}
                if ok.any():
                    timed["label_error_vs_truth"] = errors_ms(s.label[ok], s.truth[ok])
                figures[part]["hit_time"] = timed
    card["figures"] = figures
    save(out, weights, cfg, card)  # again, with the held-out figures in the card
    from spikepingpong.atomic import atomic_write_json, json_safe

    atomic_write_json(Path(out).with_suffix(".card.json"), json_safe(card))  # the card, readable beside it
    return {"card": card, "history": history, "out": str(out)}


def _subset(samples: Samples, max_train: int) -> Samples:
    """Every sample of the first max_train training contacts (episodes, in dataset order: with plans='all'
    a contact gives one sample per plan), and every validation and test sample."""
    train = np.flatnonzero(samples.split == "train")
    _, first, inverse = np.unique(samples.keys[train], axis=0, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))  # each contact's place in dataset order
    keep = np.sort(np.r_[train[rank[inverse.ravel()] < max_train], np.flatnonzero(samples.split != "train")])
    return Samples(*(getattr(samples, f)[keep] for f in Samples.__dataclass_fields__))


def training_seeds() -> set[int]:
    """The session seeds the shipped learned models (System 2, the RNN) were trained on (model cards)."""
    from spikepingpong.perception.rnn import SHIPPED as RNN
    from spikepingpong.perception.rnn import RnnHitModel
    from spikepingpong.perception.system2 import SHIPPED, System2Model

    seeds: set[int] = set()
    for path in SHIPPED.values():
        if path.is_file():
            seeds |= set(System2Model(path).card.get("session_seeds", []))
    if RNN.is_file():
        seeds |= set(RnnHitModel(RNN).card.get("session_seeds", []))
    return seeds
