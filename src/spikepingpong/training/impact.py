"""Training IMPACT (`spikepingpong train impact`) on demonstrations recorded by `collect`.

A sample is one struck shot: what the controller saw at its last plan before the contact (the last K
accepted filtered states and their mask, read back from the episode's measurements exactly as the
StrokeContext gave them, and the joints it held), the region, and the label: the adjustment it struck
with, stroke - DEFAULT_STROKE_DEG (deg, axes 3, 5, 6).

Which shots and which region:
- teacher "random" (the paper's procedure, `collect --stroke random`): the random-perturbation strokes
  whose return first landed on the opponent's half, as the landing camera measured it (not the truth),
  each labelled with the region it landed in. The label: the three angles' adjustment. The stroke was
  drawn independently of the ball, so the context of the last plan (the latest, most accurate one: the
  decision IMPACT makes at deployment) is as valid an input as the first.
- teacher "planner" (`collect --stroke planner`): every struck shot, labelled with the region aimed at
  (the planner's stroke is the answer to that question, whatever happened next). The label: the
  adjustment and the swing speed's change from 1.2 m/s (the planner chooses both).

The "landing" variant (beyond the paper) learns from the same demonstrations, each given as its target the
point its return landed on (measured by the landing camera), not the region; a demonstration with no
measured landing (a planner's return that never came down on the opponent's half) gives it none.

Split by episode (session seed and shot, hashed; the same rule as System 2's): 70 / 15 / 15, written
beside the dataset (meta/impact_split.json). The epoch is chosen on validation; test is reported once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from spikepingpong import constants as C
from spikepingpong.perception.checkpoint import write_npz
from spikepingpong.perception.ema import HISTORY
from spikepingpong.perception.impact import (
    CENTRE,
    FORMAT,
    FORMAT_VERSION,
    NORM_KEYS,
    PREDICTOR_FILTER,
    SPEED_CENTRE,
    ImpactConfig,
    config_dict,
)
from spikepingpong.training.fit import fit
from spikepingpong.training.fit import write_split as write_split_file
from spikepingpong.training.system2 import SPLITS, context_at, split_of

TEACHERS = ("random", "planner")
RELABELS = ("none", "hindsight")


@dataclass
class Demos:
    """positions, velocities (N, K, 3); mask (N, K); q (N, 6); target (N,) 'A'..'D'; label (N, 3) deg
    (N, 4 with the swing speed's change, m/s, for a planner teacher);
    keys (N, 2) (session seed, shot); split (N,) str; landing (N, 2) m measured (NaN if none); hit (N, 3) m,
    the hit point the controller aimed at in that context, and speed (N,) m/s, the swing speed it struck with
    (a fallback swing is slower than the stroke's own; None where not known)."""

    positions: np.ndarray
    velocities: np.ndarray
    mask: np.ndarray
    q: np.ndarray
    target: np.ndarray
    label: np.ndarray
    keys: np.ndarray
    split: np.ndarray
    landing: np.ndarray
    hit: np.ndarray | None = None
    speed: np.ndarray | None = None
    spin: np.ndarray | None = None  # (N, 3) rad/s: the EKF's spin estimate in that context, for EKF contexts

    def __len__(self) -> int:
        return int(self.label.shape[0])

    def select(self, sel: np.ndarray) -> Demos:
        parts: dict[str, Any] = {f: getattr(self, f) for f in self.__dataclass_fields__}
        out: dict[str, Any] = {f: None if v is None else v[sel] for f, v in parts.items()}
        return Demos(**out)

    def part(self, name: str) -> Demos:
        return self.select(self.split == name)


def _json(v) -> dict:
    return json.loads(v) if isinstance(v, str) else dict(v or {})


CONTEXTS = ("recorded", "ekf")


def ekf_replay(t: np.ndarray, p_measured: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(accepted (n,), p (n, 3), v (n, 3), spin (n, 3)) of the EKF the controller runs beside its EMA
    (`runtime.controller`: a stroke policy that reads the EKF's states), run again on an episode's recorded
    measurements: frame by frame, its update on each measured position (NaN: no measurement), its state
    after it (NaN before it has one). t (n,) s, p_measured (n, 3) m; p m, v m/s, spin rad/s. The same
    filter on the same measurements gives the same states."""
    from spikepingpong.perception.ekf import physics_ekf

    n = len(t)
    acc = np.zeros(n, bool)
    P, V, W = np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    ekf = physics_ekf()
    for j in range(n):
        z = p_measured[j]
        if np.all(np.isfinite(z)):
            st = ekf.update(float(t[j]), z)
            acc[j] = st is not None and ekf.accepted
        if ekf.x is not None:
            P[j], V[j], W[j] = ekf.x[0:3], ekf.x[3:6], ekf.x[6:9]
    return acc, P, V, W


def _episode_demo(ds, i: int, e: dict, teacher: str, k: int, stride: int = 1, context: str = "recorded"
                  ) -> tuple | str:
    """(pos, vel, mask, q, region, label, landing, hit, speed, spin) of episode i, or why it gives none.
    context "recorded": the filter states the episode recorded (its predictor's filter); "ekf": the EKF's,
    run again on its measurements (`ekf_replay`)."""
    if not e.get("hit"):
        return "no contact"
    stroke, decision = e.get("stroke_deg"), _json(e.get("decision"))
    if stroke is None or not decision:
        return "no stroke decision"
    landing = e.get("landing_measured_xy_m")
    if teacher == "random":
        if landing is None:
            return "the return never landed on the opponent's half"
        region = C.region_of(float(landing[0]), float(landing[1]))
        if region is None:
            return "the return never landed on the opponent's half"
    else:
        region = str(e.get("target"))
    try:
        m = ds.measurements(i)
    except (OSError, ValueError):
        return "unreadable measurements"
    if m is None:
        return "no measurements"
    meas: dict[str, np.ndarray] = {}
    for c in ("accepted", "p_filtered", "v_filtered", "hit_point", "new_plan"):
        if c not in m.column_names:
            return f"measurements without '{c}' (recorded by an older version)"
        v = m.column(c).to_numpy(zero_copy_only=False)
        meas[c] = np.stack(v) if v.dtype == object else v
    # the plans the stroke came from: a late correction keeps the swing's stroke, so the policy's answer on
    # its frame (a revising one is asked there too) was not the one struck (datasets recorded before the
    # column have none)
    chosen = np.asarray(meas["new_plan"], bool)
    if "late_correction" in m.column_names:
        chosen = chosen & ~np.asarray(m.column("late_correction").to_numpy(zero_copy_only=False), bool)
    plans = np.flatnonzero(chosen)
    if plans.size == 0:
        return "no plan"
    spin = np.full(3, np.nan)
    if context == "ekf":
        for c in ("t_exposure", "p_measured"):
            if c not in m.column_names:
                return f"measurements without '{c}' (recorded by an older version)"
        pm = m.column("p_measured").to_numpy(zero_copy_only=False)
        acc, P, V, W = ekf_replay(m.column("t_exposure").to_numpy(), np.stack(pm) if pm.dtype == object else pm)
        meas = {**meas, "accepted": acc, "p_filtered": P, "v_filtered": V}
        spin = W[int(plans[-1])]
    pos, vel, mask, hit = context_at(meas, int(plans[-1]), k, stride)
    q = np.asarray(decision.get("q"), float)
    if q.shape != (6,) or not (np.all(np.isfinite(pos[mask])) and np.all(np.isfinite(q))) or not mask.any():
        return "non-finite context"
    label = np.asarray(stroke, float) - CENTRE
    speed = e.get("swing_speed_mps")  # recorded where it was not the stroke's default
    speed = SPEED_CENTRE if speed is None else float(speed)
    if not np.isfinite(speed):
        return "non-finite swing speed"
    if teacher == "planner":  # the planner chooses the swing speed too: its change is a fourth label
        label = np.r_[label, speed - SPEED_CENTRE]
    xy = np.asarray(landing, float) if landing is not None else np.full(2, np.nan)
    return pos, vel, mask, q, region, label, xy, hit, speed, spin


def extract(root: Path | str, teacher: str | None = None, k: int = HISTORY, stride: int = 1,
            context: str = "recorded") -> tuple[Demos, dict]:
    """The demonstrations of a dataset and a dict: why the other episodes gave none, the teacher and the
    hit predictor (one of each per dataset). teacher None: from the episodes' recorded policy. stride: the
    contexts' rows that many accepted states apart (`ImpactConfig.stride`). context: "recorded" (the
    episodes' own filter states) or "ekf" (the EKF's, `ekf_replay`, with its spin estimate)."""
    if context not in CONTEXTS:
        raise ValueError(f"context: expected one of {CONTEXTS}, got {context!r}")
    from spikepingpong.data.dataset import EpisodeDataset

    ds = EpisodeDataset(root)
    rows = ds.episode_rows()
    policies = {str(e.get("policy") or "random") for e in rows}  # before the column: random (the only kind)
    if teacher is None:
        teacher = policies.pop() if len(policies) == 1 else ""
        if teacher not in TEACHERS:
            raise ValueError(f"{root}: episodes recorded with the stroke policies {sorted(policies | {teacher})}; "
                             f"IMPACT learns from one teacher of {TEACHERS}: name it with --teacher")
    elif teacher not in TEACHERS:
        raise ValueError(f"teacher: expected one of {TEACHERS}, got {teacher!r}")
    fields = ("positions", "velocities", "mask", "q", "target", "label", "landing", "hit", "speed", "spin")
    out: dict[str, list] = {f: [] for f in (*fields, "keys", "split")}
    skipped: dict = {}
    predictors: set[str] = set()
    for i, e in enumerate(rows):
        if e.get("policy") is not None and e.get("policy") != teacher:
            skipped[f"stroke policy {e.get('policy')}"] = skipped.get(f"stroke policy {e.get('policy')}", 0) + 1
            continue
        got = _episode_demo(ds, i, e, teacher, k, stride, context)
        if isinstance(got, str):
            skipped[got] = skipped.get(got, 0) + 1
            continue
        for f, v in zip(fields, got, strict=True):
            out[f].append(v)
        seed, shot = int(e.get("session_seed", 0)), int(e["shot"])
        out["keys"].append((seed, shot))
        out["split"].append(split_of(seed, shot))
        predictors.add(str(e.get("predictor") or "system1"))
    if not out["label"]:
        raise ValueError(f"{root}: no demonstrations ({skipped}); record some with 'spikepingpong collect --stroke "
                         "random'")
    if len(predictors) > 1:
        raise ValueError(f"{root}: episodes recorded with different hit predictors {sorted(predictors)}; IMPACT "
                         "learns one filter's states: use one dataset per predictor")
    a = {f: np.array(v) for f, v in out.items()}
    demos = Demos(a["positions"].astype(float), a["velocities"].astype(float), a["mask"].astype(bool),
                  a["q"].astype(float), a["target"].astype(str), a["label"].astype(float), a["keys"].astype(np.int64),
                  a["split"].astype(str), a["landing"].astype(float), a["hit"].astype(float),
                  a["speed"].astype(float), a["spin"].astype(float) if context == "ekf" else None)
    return demos, {"skipped": skipped, "teacher": teacher, "predictor": predictors.pop()}


def hindsight(demos: Demos, planner_config=None, tolerance_m: float = 0.02,
              planner_context: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple[Demos, dict]:
    """The random demonstrations relabelled for every region (beyond the paper): for each, the stroke that
    would have sent its ball to each region's centre, from where its own stroke did send it.

    Why: the paper's label, the region a return landed in, gives E[stroke | ball, region], the mean of the
    strokes that reached that quarter, and that mean misses it twice over. (1) A depth is reached by a
    drive and by a lob alike (the return's length rises and falls again with the face's pitch), so the
    mean of the two lies between them, at the pitch of the longest return. (2) Where the context does not
    fix where the ball's return would land (System 1's states leave a good part of it open), the random
    part of the landing is mistaken for the stroke's. On development seed 9100 the paper's IMPACT landed
    44 cm long of the short targets and 16 cm short of the long ones.

    Relabelled, a demonstration that landed at L with stroke s says: from this ball, a stroke that moves
    the return by T - L lands at T. Our physics (`control.planner`, from this context, as the planner
    would see it) gives where s, struck at its recorded swing speed, lands in the model, M(s); the
    planner then solves, from its prior's mean as always, for the stroke whose model landing is
    M(s) + T - L (the model's error for this ball taken as measured), with its net-clearance band
    choosing one branch, drive or lob, for every label and the arm's reach checked. It chooses the
    swing speed too (at the demonstrations' one speed the band holds few long returns), so the label has
    the fourth column a planner teacher's has. Every demonstration so teaches all four regions; what the
    context cannot know about the ball stays in the label as noise around a stroke of one branch.

    planner_context: (positions, velocities, mask), one row per demonstration, the contexts the planner's
    model reads the ball from, where they are not the demonstrations' own (a strided model's inputs are
    relabelled from the last K states, as a stride of 1 is: the same labels, other inputs).

    Kept: the (demonstration, region) pairs whose solve is feasible and lands within tolerance_m of its goal
    in the model. Returns the relabelled demonstrations (target: the region; label: the new adjustment and
    the swing speed's change from SPEED_CENTRE; landing: the region's centre, the point the label aims at)
    and what was dropped."""
    from spikepingpong.control.planner import StrokePlanner

    if demos.hit is None or demos.label.shape[1] != 3:
        raise ValueError("hindsight relabelling needs random demonstrations (three angles) with their hit points")
    planner = StrokePlanner(planner_config)
    if not planner.config.plan_speed:
        raise ValueError("hindsight relabelling plans the swing speed: a planner config with plan_speed")
    goals = np.array([C.TARGETS[t] for t in C.TARGET_NAMES])
    rows, labels, targets = [], [], []
    dropped = {"no measured landing or hit point": 0, "the model's return of the stroke does not land": 0,
               "no feasible stroke lands at the goal in the model": 0}
    for i in range(len(demos)):
        land, hit = demos.landing[i], demos.hit[i]
        if not (np.all(np.isfinite(land)) and np.all(np.isfinite(hit))):
            dropped["no measured landing or hit point"] += 4
            continue
        planner.reset()
        P, V, M = (demos.positions, demos.velocities, demos.mask) if planner_context is None else planner_context
        m = M[i]
        w = None if demos.spin is None or not np.all(np.isfinite(demos.spin[i])) else demos.spin[i]
        ball = planner.incoming(P[i][m], V[i][m], int(m.sum()), hit, spin=w)  # the EKF's spin where it has one
        speed = SPEED_CENTRE if demos.speed is None else float(demos.speed[i])  # as struck (a fallback: slower)
        r = planner.landing(np.r_[CENTRE + demos.label[i], speed][None], ball)
        if not (r["hit"][0] and r["landed"][0]):
            dropped["the model's return of the stroke does not land"] += 4
            continue
        for j, goal in enumerate(r["xy"][0] + goals - land):
            planner.reset()
            plan = planner.plan(ball, (float(goal[0]), float(goal[1])))
            if not (plan.feasible and plan.miss_m < tolerance_m):
                dropped["no feasible stroke lands at the goal in the model"] += 1
                continue
            rows.append(i)
            labels.append(np.r_[plan.stroke_deg - CENTRE, plan.swing_speed - SPEED_CENTRE])
            targets.append(C.TARGET_NAMES[j])
    if not rows:
        raise ValueError(f"hindsight relabelling kept no demonstration ({dropped})")
    out = demos.select(np.array(rows))
    out.label = np.array(labels)
    out.target = np.array(targets)
    out.landing = goals[[C.TARGET_NAMES.index(t) for t in targets]]
    out.speed = SPEED_CENTRE + out.label[:, 3]  # the speed the new label strikes with
    return out, {"method": "hindsight", "demonstrations": len(demos), "relabelled": len(rows),
                 "from_demonstrations": len(set(rows)), "dropped_pairs": dropped}


def normaliser(d: Demos) -> dict[str, np.ndarray]:
    """Positions to [0, 1] by their range (the paper's), velocities, joints and the label standard-scaled."""
    p, v = d.positions[d.mask], d.velocities[d.mask]
    return {"p_min": p.min(0), "p_span": np.maximum(p.max(0) - p.min(0), 1e-6), "v_mean": v.mean(0),
            "v_std": np.maximum(v.std(0), 1e-6), "q_mean": d.q.mean(0),
            # the simulated arm starts every shot exactly at the ready pose, so the joints barely vary in the
            # data; a floor of 0.05 rad keeps a real arm's few-mrad offsets from looking like many sigmas
            "q_std": np.maximum(d.q.std(0), 0.05),
            "y_mean": d.label.mean(0), "y_std": np.maximum(d.label.std(0), 1e-3)}


def build_net(cfg: ImpactConfig):
    """The torch module mirroring `perception.impact.forward` (same names, same operations)."""
    import torch
    from torch import nn

    d = cfg.d_model

    def mlp(n_in: int, n_out: int = d) -> nn.Sequential:
        return nn.Sequential(nn.Linear(n_in, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout),
                             nn.Linear(cfg.hidden, n_out))

    class Layer(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.qkv, self.out = nn.Linear(d, 3 * d), nn.Linear(d, d)
            self.ff1, self.ff2 = nn.Linear(d, cfg.ff), nn.Linear(cfg.ff, d)
            self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
            self.drop = nn.Dropout(cfg.dropout)

        def forward(self, x, valid):
            b, t, _ = x.shape
            nh, dh = cfg.heads, d // cfg.heads
            q, kk, v = (a.reshape(b, t, nh, dh).transpose(1, 2) for a in self.qkv(x).split(d, dim=-1))
            att = (q @ kk.transpose(-1, -2) / dh**0.5).masked_fill(~valid[:, None, None, :], float("-inf"))
            att = torch.softmax(att, dim=-1)
            o = self.out((self.drop(att) @ v).transpose(1, 2).reshape(b, t, d))
            x = self.norm1(x + self.drop(o))
            return self.norm2(x + self.drop(self.ff2(self.drop(torch.relu(self.ff1(x))))))

    class ImpactNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.enc_p, self.enc_v, self.enc_q = mlp(3), mlp(3), mlp(6)
            if cfg.target_token:
                self.enc_g = mlp(2 if cfg.variant == "landing" else 4)
            self.row_embedding = nn.Parameter(0.1 * torch.randn(cfg.k, d))
            self.type_embedding = nn.Parameter(0.1 * torch.randn(2, d))
            self.layers = nn.ModuleList(Layer() for _ in range(cfg.layers))
            self.head = mlp(d, 3 + cfg.speed)

        def forward(self, xp, xv, m, xq, xg):
            traj = self.enc_p(xp) + self.enc_v(xv) + self.row_embedding
            extra = [self.enc_q(xq) + self.type_embedding[0]]
            if cfg.target_token:
                extra.append(self.enc_g(xg) + self.type_embedding[1])
            x = torch.cat([traj, torch.stack(extra, dim=1)], dim=1)
            valid = torch.cat([m > 0.5, torch.ones(m.shape[0], len(extra), dtype=torch.bool)], dim=1)
            for layer in self.layers:
                x = layer(x, valid)
            vf = valid.float()[..., None]
            return self.head((x * vf).sum(1) / vf.sum(1))

    return ImpactNet()


def _tensors(d: Demos, norm: dict[str, np.ndarray], variant: str = "onehot"):
    import torch

    from spikepingpong.perception.impact import features

    xs = features(d.positions, d.velocities, d.mask, d.q, d.landing if variant == "landing" else d.target, norm,
                  variant)
    y = (d.label - norm["y_mean"]) / norm["y_std"]
    return tuple(torch.as_tensor(a, dtype=torch.float32) for a in (*xs, y))


def train(demos: Demos, cfg: ImpactConfig, epochs: int = 100, batch: int = 4, lr: float = 1e-3, seed: int = 0,
          progress=None, init=None) -> tuple[dict[str, np.ndarray], dict]:
    """Train on the train part (every region, or one model per region for `per-region`; the demonstrations
    with a measured landing for `landing`); the weights
    and normalisers (prefixed per region) as NumPy arrays, and the history (one per model).

    init: an `ImpactModel` to fine-tune: its weights are the start and its normalisers are kept (the few
    new demonstrations are scaled as the model was trained; refitting them to a small set would move
    every input the model knows). Its config must be `cfg`'s shape."""
    import torch

    weights: dict[str, np.ndarray] = {}
    history: dict = {}
    for pre in cfg.prefixes:
        part = demos if not pre else demos.select(demos.target == pre[:-1])
        if cfg.variant == "landing":
            part = part.select(np.all(np.isfinite(part.landing), axis=1))
        tr, va = part.part("train"), part.part("val")
        if len(tr) < 2 or len(va) < 1:
            raise ValueError(f"too few demonstrations to train{' for region ' + pre[:-1] if pre else ''}: "
                             f"{len(tr)} in train, {len(va)} in validation (need at least 2 and 1)")
        torch.manual_seed(seed)
        norm = normaliser(tr) if init is None else {k: np.asarray(v, float) for k, v in init.norm[pre].items()}
        net = build_net(cfg)
        if init is not None:
            net.load_state_dict({k: torch.as_tensor(v) for k, v in init.weights[pre].items()})
        *x, y = _tensors(tr, norm, cfg.variant)
        *vx, vy = _tensors(va, norm, cfg.variant)
        val_mae: list[float] = []

        def on_epoch(epoch, tl, vl, pv, va=va, norm=norm, pre=pre, val_mae=val_mae):
            val_mae.append(float(np.abs(pv * norm["y_std"] + norm["y_mean"] - va.label).mean()))
            if progress is not None:
                progress(pre[:-1] or "all", epoch, tl, vl, val_mae[-1])

        state, hist = fit(net, tuple(x), y, tuple(vx), vy, epochs, batch, lr, seed, on_epoch)
        hist["val_mae_deg"] = val_mae
        history[pre[:-1] or "all"] = hist
        weights.update({pre + k: v for k, v in state.items()})
        weights.update({f"{pre}norm.{k}": np.asarray(norm[k], float) for k in NORM_KEYS})
    return weights, history


def save(path: Path | str, weights: dict[str, np.ndarray], cfg: ImpactConfig, card: dict) -> None:
    write_npz(path, {"format": FORMAT, "format_version": FORMAT_VERSION, "config": config_dict(cfg), "card": card},
              weights)


def write_split(root: Path | str, d: Demos) -> Path:
    """meta/impact_split.json beside the dataset: the rule and every demonstration's part."""
    return write_split_file(root, "impact_split.json", d.keys, d.split)


def plot_history(history: dict, path: Path | str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spikepingpong.atomic import atomic_save_figure

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for name, h in history.items():
        ax[0].plot(h["train_loss"], label=f"{name} train")
        ax[0].plot(h["val_loss"], ls="--", label=f"{name} validation")
        ax[1].plot(h["val_mae_deg"], label=f"{name} (kept: epoch {h['best_epoch']})")
    ax[0].set(yscale="log", xlabel="epoch", ylabel="MSE (standard-scaled adjustment)")
    ax[1].set(xlabel="epoch", ylabel="validation MAE (deg, per angle)")
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def fit_and_save(dataset: Path | str, out: Path | str, variant: str = "onehot", teacher: str | None = None,
                 epochs: int = 100, batch: int = 4, seed: int = 0, cfg: ImpactConfig | None = None, progress=None,
                 max_train: int | None = None, init: Path | str | None = None, lr: float | None = None,
                 max_demos: int | None = None, relabel: str = "none", stride: int | None = None,
                 context: str | None = None) -> dict:
    """Extract, split, train, save the checkpoint with its model card and score it through the saved file
    (the adjustment's error on the validation and test parts). max_train: the first n training
    demonstrations only (the learning curve). Closed-loop success is `spikepingpong eval`'s.

    init: a checkpoint to fine-tune (the human-player adaptation): its shape, variant, predictor and
    teacher are kept, and so are its normalisers; lr defaults to 1e-3 from scratch, 3e-4 when fine-tuning.
    max_demos: the dataset's first n demonstrations only, in recording order, before the split (the
    paper fine-tunes on 100 demonstrations of one player).
    relabel: "none" (the paper's labels) or "hindsight" (`hindsight`: random demonstrations only; each
    relabelled for all four regions, with the swing speed).
    stride: the contexts' rows that many accepted states apart (`ImpactConfig.stride`; default 1, or the
    fine-tuned model's). context: "recorded" (default: the states the episodes recorded, their predictor's
    filter) or "ekf" (the EKF's, run again on the measurements: a model that reads an EKF beside System 1's
    EMA; `ImpactConfig.context_filter`)."""
    from spikepingpong.atomic import atomic_write_json, json_safe
    from spikepingpong.perception.impact import ImpactModel
    from spikepingpong.version import code_version

    base = None
    if init is not None:
        base = ImpactModel(init)
        if teacher is None:
            teacher = base.config.teacher
    if relabel not in RELABELS:
        raise ValueError(f"relabel: expected one of {RELABELS}, got {relabel!r}")
    if base is not None:
        if stride is not None and stride != base.config.stride:
            raise ValueError(f"{init}: its contexts' rows are {base.config.stride} states apart; it cannot be "
                             f"fine-tuned with stride {stride}")
        stride = base.config.stride
        base_filter = base.config.context_filter or PREDICTOR_FILTER[base.config.predictor]
        if context is None:  # an EKF-trained model is fine-tuned on the EKF's states, whatever the dataset recorded
            context = "ekf" if base_filter == "EKF" else "recorded"
    stride = 1 if stride is None else int(stride)
    context = context or "recorded"
    ImpactConfig(stride=stride)  # a stride out of range is refused before the dataset is read
    demos, info = extract(dataset, teacher, stride=stride, context=context)
    if base is not None:  # the states it was trained on and the ones it would be fine-tuned on: one filter
        data_filter = "EKF" if context == "ekf" else PREDICTOR_FILTER[info["predictor"]]
        if data_filter != base_filter:
            raise ValueError(f"{init}: trained on {base_filter} states; {dataset} gives {data_filter} ones with "
                             f"--context {context} (fine-tune an EKF model with --context ekf, an EMA one on an "
                             "EMA predictor's dataset)")
    if relabel == "hindsight" and info["teacher"] != "random":
        raise ValueError(f"hindsight relabelling learns from random demonstrations; {dataset} holds the "
                         f"{info['teacher']} teacher's")
    if max_demos is not None:
        if max_demos < 3:
            raise ValueError(f"max_demos: expected at least 3 demonstrations, got {max_demos}")
        if len(demos) < max_demos:
            raise ValueError(f"{dataset}: {len(demos)} demonstrations, fewer than the {max_demos} asked for; "
                             "record more episodes")
        demos = demos.select(np.arange(len(demos)) < max_demos)
    split_path = write_split(dataset, demos)
    if max_train is not None:
        keep = np.flatnonzero(demos.split == "train")[max_train:]
        sel = np.ones(len(demos), bool)
        sel[keep] = False
        demos = demos.select(sel)
    relabelled = None
    with_speed = relabel == "hindsight" or demos.label.shape[1] == 4  # a relabelled label has the swing speed
    if base is not None and base.config.speed != with_speed:  # checked before the relabelling's minutes
        raise ValueError(f"{init}: a model {'with' if base.config.speed else 'without'} the swing speed cannot be "
                         f"fine-tuned on a {info['teacher']} teacher's demonstrations"
                         + (" relabelled in hindsight (their labels have it)" if relabel == "hindsight" else ""))
    if relabel == "hindsight":
        last_k = None
        if stride != 1:  # the planner's model reads each ball from the last K states, whatever the inputs' stride
            last, _ = extract(dataset, teacher, stride=1, context=context)
            at = {tuple(k): j for j, k in enumerate(last.keys.tolist())}
            have = np.array([tuple(k) in at for k in demos.keys.tolist()], bool)
            demos = demos.select(have)  # (a context finite at one stride and not at the other: none seen)
            idx = np.array([at[tuple(k)] for k in demos.keys.tolist()], int)
            last_k = (last.positions[idx], last.velocities[idx], last.mask[idx])
        demos, relabelled = hindsight(demos, planner_context=last_k)
    if base is not None:
        cfg = base.config
        variant = cfg.variant
    else:
        cfg = replace(cfg or ImpactConfig(), variant=variant, predictor=info["predictor"], teacher=info["teacher"],
                      speed=demos.label.shape[1] == 4, stride=stride,
                      context_filter="EKF" if context == "ekf" else "")
    lr = lr if lr is not None else (1e-3 if base is None else 3e-4)
    weights, history = train(demos, cfg, epochs=epochs, batch=batch, lr=lr, seed=seed, progress=progress, init=base)
    counts = {p: int((demos.split == p).sum()) for p in SPLITS}
    card = {"model": f"IMPACT ({variant}): MLP encoders, a Transformer encoder over K trajectory tokens, a robot token"
                     + {"onehot": " and a target token (the region)", "per-region": " (one model per target region)",
               "landing": " and a target token (a point: each demonstration's measured landing)"}[variant],
            "data": str(Path(dataset).resolve().name), "teacher": info["teacher"], "predictor": info["predictor"],
            "labels": ("stroke - (15, 60, 0) deg, axes 3, 5, 6" + (", region of the measured landing"
                                                                   if info["teacher"] == "random" else
                                                                   ", region aimed at"))
            if relabelled is None else
            ("hindsight: each demonstration relabelled for every region, the planner's stroke and swing speed "
             "(axes 3, 5, 6 - (15, 60, 0) deg; m/s - 1.2) whose model return moves the measured landing to the "
             "region's centre"),
            "split": {"rule": "episode hash 70/15/15", "counts": counts, "file": split_path.name},
            "by_region": {t: int((demos.target == t).sum()) for t in C.TARGET_NAMES},
            "context": f"K = {cfg.k} filtered states, {cfg.stride} accepted state(s) apart, "
                       + ("the EKF's (run again on the recorded measurements)" if cfg.context_filter == "EKF"
                          else "as recorded (the predictor's filter)"),
            "seed": seed, "epochs": epochs, "batch": batch,
            "optimiser": f"Adam {lr:g}, cosine annealing, batch {batch}",
            "best_epoch": {k: h["best_epoch"] for k, h in history.items()}, "code_version": code_version(),
            "skipped_episodes": info["skipped"], "relabel": relabelled or {"method": "none"},
            "session_seeds": sorted({int(a) for a in demos.keys[:, 0]})}
    if base is not None:
        card["fine_tuned_from"] = {"file": base.path.name, "card": {k: base.card.get(k) for k in
                                                                     ("data", "session_seeds", "code_version")},
                                   "normalisers": "kept from the base model"}
        card["session_seeds"] = sorted(set(card["session_seeds"]) | set(base.card.get("session_seeds", [])))
    save(out, weights, cfg, card)
    model = ImpactModel(out)
    figures = {}
    for part in ("val", "test"):
        d = demos.part(part)
        if len(d):
            if variant == "landing":
                d = d.select(np.all(np.isfinite(d.landing), axis=1))
            goal = list(d.landing) if variant == "landing" else d.target
            pred = model.predict(d.positions, d.velocities, d.mask, d.q, goal)
            mean = demos.part("train").label.mean(0)
            figures[part] = {"mae_deg": np.abs(pred - d.label).mean(0).tolist(),
                             "mae_deg_mean_stroke": np.abs(d.label - mean).mean(0).tolist(), "n": len(d)}
    card["figures"] = figures
    save(out, weights, cfg, card)
    atomic_write_json(Path(out).with_suffix(".card.json"), json_safe(card))
    plot_history(history, Path(out).with_suffix(".history.png"))
    return {"card": card, "history": history, "out": str(out)}
