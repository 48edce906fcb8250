"""Training the learned ball detector (`spikepingpong train detector`) on rendered frames.

Rendered frames from the simulated camera are cropped around the ball (96 x 96, the ball anywhere
inside) and a quarter of them where there is none; the target is a soft peak at the ball's 4 x 4
cell. The paper's two-phase recipe: train on everything, then weigh the crops it got wrong four
times and train again. The weights are written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spikepingpong.perception.learned import MODEL_PATH, STRIDE, build_net


def _crops(n_frames: int, seed: int, size: int = 96):
    """(images (n, size, size, 3) uint8, target cells (n, 2) or -1, ball centre in the crop (n, 2))."""
    from spikepingpong.sim.detection_frames import frames

    rng = np.random.default_rng(seed)
    imgs, cells, centres = [], [], []
    for bgr, truth in frames(n_frames, n_frames // 4, seed):
        h, w = bgr.shape[:2]
        if truth is not None and 0 <= truth[0] < w and 0 <= truth[1] < h:
            x0 = int(np.clip(truth[0] - rng.uniform(8, size - 8), 0, w - size))
            y0 = int(np.clip(truth[1] - rng.uniform(8, size - 8), 0, h - size))
            cu, cv = truth[0] - x0, truth[1] - y0
            cells.append((int(cv // STRIDE), int(cu // STRIDE)) if 0 <= cu < size and 0 <= cv < size else (-1, -1))
            centres.append((cu, cv))
        else:
            x0, y0 = int(rng.integers(0, w - size)), int(rng.integers(0, h - size))
            cells.append((-1, -1))
            centres.append((np.nan, np.nan))
        imgs.append(bgr[y0:y0 + size, x0:x0 + size])
    return np.array(imgs), np.array(cells), np.array(centres)


def train(out: Path | str = MODEL_PATH, n_frames: int = 3000, epochs: int = 14, reweight_epochs: int = 5,
          seed: int = 100, progress=None) -> dict:
    """Train the detector on rendered frames (two phases) and save its weights atomically."""
    import io

    import torch
    import torch.nn.functional as F

    from spikepingpong.atomic import atomic_write_bytes

    torch.manual_seed(seed)
    imgs, cells, _ = _crops(n_frames, seed)
    x = torch.from_numpy(imgs).permute(0, 3, 1, 2).float().div_(255.0)
    gh = gw = imgs.shape[1] // STRIDE
    target = torch.zeros(len(imgs), 1, gh, gw)
    yy, xx = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    for i, (cv, cu) in enumerate(cells):
        if cv >= 0:
            target[i, 0] = torch.exp(-((yy - cv) ** 2 + (xx - cu) ** 2) / 1.0)  # a soft peak at the cell
    net = build_net()
    weights = torch.ones(len(imgs))

    def run_epochs(n_epochs: int) -> None:
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        steps = n_epochs * ((len(imgs) + 63) // 64)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
        for _ in range(n_epochs):
            perm = torch.randperm(len(imgs))
            for b in range(0, len(imgs), 64):
                idx = perm[b:b + 64]
                logits = net(x[idx])
                t = target[idx]
                # focal-style weighting: the peak cell counts as much as all the background together
                loss = F.binary_cross_entropy_with_logits(logits, t, reduction="none")
                pos = (t > 0.5).float()
                w = 1.0 + 200.0 * pos
                loss = ((loss * w).mean(dim=(1, 2, 3)) * weights[idx]).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
            if progress is not None:
                progress()

    def wrong() -> torch.Tensor:
        with torch.no_grad():
            hm = torch.sigmoid(net(x))[:, 0]
        flat = hm.reshape(len(imgs), -1)
        best = flat.argmax(1)
        has = torch.from_numpy(cells[:, 0] >= 0)
        near = ((best // gw - torch.from_numpy(cells[:, 0])).abs() <= 1) & (
            (best % gw - torch.from_numpy(cells[:, 1])).abs() <= 1)  # the refinement window covers a neighbour
        hit = (flat.max(1).values > 0.5) & near
        empty_ok = flat.max(1).values <= 0.5
        return torch.where(has, ~hit, ~empty_ok)

    run_epochs(epochs)  # phase 1: everything
    miss1 = wrong()
    weights = torch.where(miss1, torch.tensor(4.0), torch.tensor(1.0))  # phase 2: the frames it got wrong
    run_epochs(reweight_epochs)
    miss2 = wrong()
    buf = io.BytesIO()
    torch.save({"c1": 8, "c2": 12, "weights": net.state_dict(), "trained_on": n_frames, "seed": seed}, buf)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, buf.getvalue())
    return {"crops": len(imgs), "wrong_after_phase1": int(miss1.sum()), "wrong_after_phase2": int(miss2.sum()),
            "path": str(out)}
