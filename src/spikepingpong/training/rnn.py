"""Training the RNN hit predictor (`spikepingpong train rnn`), the paper's RNN-based baseline.

Its target is what a team without a spike camera has: where and when the RGB-D camera's own 3-D
measurements cross the hitting plane (a quadratic in time through the last measurements before the
ball turns back, solved for y = y_hit), not the spike labels and not the simulator's truth. One sample
per accepted frame from the first plan of a shot on (the states a predictor is asked about), inputs the
last K filtered states then. Split by episode as System 2's (the same hash).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.perception.checkpoint import write_npz
from spikepingpong.perception.contact_time import SPLIT_TOLERANCE_S, contact_from_track
from spikepingpong.perception.ema import HISTORY
from spikepingpong.perception.rnn import FORMAT, FORMAT_VERSION, NORM_KEYS, rnn_inputs
from spikepingpong.training.fit import fit
from spikepingpong.training.system2 import context_at, split_of

HIDDEN = 64


def measured_crossing(t: np.ndarray, p: np.ndarray, y_hit: float = C.HITTING_PLANE_Y,
                      last: int = 8) -> tuple[np.ndarray, float] | None:
    """((x, z) m, time s) where the measured points p (N, 3) at t (N,) cross y = y_hit, from a quadratic
    in time through the last `last` points before the contact; None if it cannot.

    The contact is where the track's two legs meet (`perception.contact_time`), else the first step away
    from the robot. The first step alone is not enough: after a contact a few ms after a frame, a slow
    return can leave the next point still nearer the robot, and a quadratic bent through it puts the
    crossing 5-25 ms late."""
    ok = np.all(np.isfinite(p), axis=1) & np.isfinite(t)
    t, p = t[ok], p[ok]
    if len(t) < 4:
        return None
    try:
        contact = contact_from_track(t, p) if np.all(np.diff(t) > 0) else None
    except ValueError:
        contact = None
    if contact is not None:
        # the points measured before it (the refined contact may lie up to SPLIT_TOLERANCE_S past the first
        # outgoing frame: that frame is not incoming)
        end = int(np.searchsorted(t, contact.t - SPLIT_TOLERANCE_S))
    else:
        turn = np.flatnonzero(np.diff(p[:, 1]) > 0)  # the first step away from the robot
        end = int(turn[0]) + 1 if turn.size else len(t)
    t, p = t[max(0, end - last):end], p[max(0, end - last):end]
    if len(t) < 4 or p[-1, 1] - y_hit > 0.3:
        return None  # too few points, or the last one too far from the plane to extrapolate
    c = [np.polyfit(t - t[-1], p[:, a], 2) for a in range(3)]
    roots = np.roots(c[1] - np.array([0.0, 0.0, y_hit]))
    real = roots[np.isreal(roots)].real
    near = real[(real > -0.1) & (real < 0.3)]
    if near.size == 0:
        return None
    s = float(near[np.argmin(np.abs(near))])
    return np.array([np.polyval(c[0], s), np.polyval(c[2], s)]), float(t[-1] + s)


def extract(root: Path | str, k: int = HISTORY) -> dict[str, np.ndarray]:
    """Samples: positions, velocities (N, K, 3), mask (N, K), target (N, 3) x, z, dt; keys (N, 2), split (N,)."""
    from spikepingpong.data.dataset import EpisodeDataset

    ds = EpisodeDataset(root)
    out: dict[str, list] = {f: [] for f in ("positions", "velocities", "mask", "target", "keys", "split")}
    for i, e in enumerate(ds.episode_rows()):
        try:
            m = ds.measurements(i)
        except (OSError, ValueError):  # indexed but unreadable: left out (dataset info --check names it)
            continue
        if m is None:
            continue
        cols = ("t_exposure", "p_measured", "accepted", "p_filtered", "v_filtered", "hit_point", "new_plan")
        if not set(cols) <= set(m.column_names):
            continue  # recorded by an older version without these columns
        meas = {}
        for c in cols:
            v = m.column(c).to_numpy(zero_copy_only=False)
            meas[c] = np.stack(v) if v.dtype == object else v
        cross = measured_crossing(np.asarray(meas["t_exposure"], float), np.asarray(meas["p_measured"], float))
        plans = np.flatnonzero(meas["new_plan"])
        if cross is None or plans.size == 0:
            continue
        seed, shot = int(e.get("session_seed", 0)), int(e["shot"])
        part = split_of(seed, shot)
        for f in range(int(plans[0]), len(meas["accepted"])):
            if not meas["accepted"][f] or meas["t_exposure"][f] >= cross[1]:
                continue
            pos, vel, mask, _ = context_at(meas, f, k)
            last_t = float(meas["t_exposure"][f])
            out["positions"].append(pos)
            out["velocities"].append(vel)
            out["mask"].append(mask)
            out["target"].append([cross[0][0], cross[0][1], cross[1] - last_t])
            out["keys"].append((seed, shot))
            out["split"].append(part)
    if not out["target"]:
        raise ValueError(f"{root}: no episode with a measured crossing of the hitting plane")
    arr = {f: np.array(v) for f, v in out.items()}
    arr["mask"] = arr["mask"].astype(bool)
    return arr


def train(samples: dict[str, np.ndarray], epochs: int = 60, batch: int = 64, lr: float = 1e-3, seed: int = 0,
          progress=None) -> tuple[dict[str, np.ndarray], dict]:
    """Train on the train part, keep the epoch with the lowest validation loss (Adam, cosine, MSE)."""
    import torch
    from torch import nn

    torch.manual_seed(seed)
    tr = {k: v[samples["split"] == "train"] for k, v in samples.items()}
    va = {k: v[samples["split"] == "val"] for k, v in samples.items()}
    if len(tr["target"]) < 2 or len(va["target"]) < 1:
        raise ValueError(f"too few samples: {len(tr['target'])} train, {len(va['target'])} validation")
    p, v = tr["positions"][tr["mask"]], tr["velocities"][tr["mask"]]
    norm = {"p_min": p.min(0), "p_span": np.maximum(p.max(0) - p.min(0), 1e-6), "v_mean": v.mean(0),
            "v_std": np.maximum(v.std(0), 1e-6), "y_mean": tr["target"].mean(0),
            "y_std": np.maximum(tr["target"].std(0), 1e-6)}

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.rnn = nn.RNN(7, HIDDEN, batch_first=True, nonlinearity="tanh")
            self.head = nn.Linear(HIDDEN, 3)

        def forward(self, x):
            _, h = self.rnn(x)
            return self.head(h[-1])

    def tensors(s):
        x = rnn_inputs(s["positions"], s["velocities"], s["mask"], norm)
        y = (s["target"] - norm["y_mean"]) / norm["y_std"]
        return torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)

    net = Net()
    x, y = tensors(tr)
    vx, vy = tensors(va)
    state, hist = fit(net, (x,), y, (vx,), vy, epochs, batch, lr, seed,
                      None if progress is None else (lambda e, tl, vl, _pv: progress(e, tl, vl)))
    weights = dict(state)
    weights.update({"norm." + k: np.asarray(norm[k], float) for k in NORM_KEYS})
    return weights, hist


def save(path: Path | str, weights: dict[str, np.ndarray], card: dict) -> None:
    write_npz(path, {"format": FORMAT, "format_version": FORMAT_VERSION, "k": HISTORY, "hidden": HIDDEN,
                     "y_hit": C.HITTING_PLANE_Y, "card": card}, weights)


def fit_and_save(dataset: Path | str, out: Path | str, epochs: int = 60, seed: int = 0, progress=None) -> dict:
    """Extract, train, save with a model card, and score validation and test (through the saved file)."""
    from spikepingpong.perception.rnn import RnnHitModel
    from spikepingpong.version import code_version

    s = extract(dataset)
    weights, hist = train(s, epochs=epochs, seed=seed, progress=progress)
    counts = {p: int((s["split"] == p).sum()) for p in ("train", "val", "test")}
    card = {"model": "Elman RNN hit predictor (the paper's RNN-based baseline)", "data": Path(dataset).name,
            "target": "the RGB-D measurements' own crossing of the hitting plane (x, z, dt)",
            "split": {"rule": "episode hash 70/15/15 (as System 2)", "counts": counts}, "seed": seed,
            "epochs": epochs, "best_epoch": hist["best_epoch"], "code_version": code_version(),
            "session_seeds": sorted({int(a) for a in s["keys"][:, 0]})}
    save(out, weights, card)
    model = RnnHitModel(out)
    figures = {}
    for part in ("val", "test"):
        sel = s["split"] == part
        if sel.any():
            pred = model.predict(s["positions"][sel], s["velocities"][sel], s["mask"][sel])
            err = pred - s["target"][sel]
            figures[part] = {"point_mae_mm": float(1000 * np.hypot(err[:, 0], err[:, 1]).mean()),
                             "time_mae_ms": float(1000 * np.abs(err[:, 2]).mean()), "n": int(sel.sum())}
    card["figures"] = figures
    save(out, weights, card)
    from spikepingpong.atomic import atomic_write_json, json_safe

    atomic_write_json(Path(out).with_suffix(".card.json"), json_safe(card))  # the card, readable beside it
    return {"card": card, "history": hist, "out": str(out)}
