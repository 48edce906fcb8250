"""The training loop every learned model here shares: Adam, cosine annealing over the epochs, mean
squared error on standard-scaled targets, minibatches in a seeded random order, and the state with the
lowest validation loss kept (the test part is never seen here)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np


def write_split(root, name: str, keys: np.ndarray, split: np.ndarray) -> Path:
    """meta/NAME beside a dataset: the split rule (training.system2.split_of) and every episode's part."""
    from spikepingpong.atomic import atomic_write_json

    path = Path(root) / "meta" / name
    parts = {p: [[int(a), int(b)] for (a, b), q in zip(keys, split, strict=True) if q == p]
             for p in ("train", "val", "test")}
    atomic_write_json(path, {"rule": "sha256('session_seed:shot') % 100: < 70 train, < 85 val, else test",
                             "episodes": parts})
    return path


def fit(net, inputs: tuple, y, val_inputs: tuple, val_y, epochs: int, batch: int, lr: float, seed: int,
        on_epoch: Callable | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Train `net` (a torch module called as net(*inputs)); (best state as NumPy arrays, history with
    train_loss, val_loss and best_epoch). on_epoch(epoch, train_loss, val_loss, val_prediction)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # these nets are small: one thread is faster than several (measured: 5 vs 13 ms a step)
    try:
        return _fit(net, inputs, y, val_inputs, val_y, epochs, batch, lr, seed, on_epoch)
    finally:
        torch.set_num_threads(threads)


def _fit(net, inputs: tuple, y, val_inputs: tuple, val_y, epochs: int, batch: int, lr: float, seed: int,
         on_epoch: Callable | None) -> tuple[dict[str, np.ndarray], dict]:
    import torch

    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    gen = torch.Generator().manual_seed(seed)
    hist: dict = {"train_loss": [], "val_loss": []}
    best: tuple[float, dict[str, np.ndarray], int] = (np.inf, {}, -1)
    for epoch in range(epochs):
        net.train()
        order = torch.randperm(len(y), generator=gen)
        total = 0.0
        for i in range(0, len(y), batch):
            j = order[i:i + batch]
            opt.zero_grad()
            loss = torch.mean((net(*(a[j] for a in inputs)) - y[j]) ** 2)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(j)
        sched.step()
        net.eval()
        with torch.no_grad():
            pv = net(*val_inputs)
            vloss = float(torch.mean((pv - val_y) ** 2))
        hist["train_loss"].append(total / len(y))
        hist["val_loss"].append(vloss)
        if vloss < best[0]:
            best = (vloss, {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}, epoch)
        if on_epoch is not None:
            on_epoch(epoch, total / len(y), vloss, pv.numpy())
    hist["best_epoch"] = best[2]
    return dict(best[1]), hist
