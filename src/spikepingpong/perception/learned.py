"""A small learned ball detector in plain PyTorch (no torchvision): a CenterNet-like heatmap network.

Three strided convolutions turn a 640 x 480 BGR image into a 160 x 120 map of "a ball's centre is in
this 4 x 4 cell" logits (in the spirit of the paper's YOLOv4-tiny, at a fraction of its size). The
network finds the ball; the sub-pixel centre then comes from the orange-weighted centroid in a
window around its cell, as in the classical detector (a stride-4 network alone is not sub-pixel).

Training lives in `spikepingpong.training.detector` (it renders frames with the simulator, which
perception must not import); the trained weights ship with the package (models/detector_v1.pt).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spikepingpong.perception.detect import Detection, orange_centroid

STRIDE = 4
MODEL_PATH = Path(__file__).parent / "models" / "detector_v1.pt"


def build_net(c1: int = 8, c2: int = 12):
    import torch.nn as nn

    return nn.Sequential(
        nn.Conv2d(3, c1, 3, stride=2, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(c2, c2, 3, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(c2, 1, 1),
    )


def _to_tensor(bgr: np.ndarray):
    import torch

    return torch.from_numpy(np.ascontiguousarray(bgr)).permute(2, 0, 1).float().div_(255.0).unsqueeze(0)


class LearnedDetector:
    """The heatmap network with its weights (by default the shipped model)."""

    def __init__(self, path: Path | str | None = None, threshold: float = 0.5):
        import torch

        self.path = Path(path) if path is not None else MODEL_PATH
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no detector weights; train them with 'spikepingpong train detector'")
        state = torch.load(self.path, map_location="cpu", weights_only=True)
        self.net = build_net(int(state["c1"]), int(state["c2"]))
        self.net.load_state_dict(state["weights"])
        self.net.eval()
        self.threshold = threshold

    def heatmap(self, bgr: np.ndarray) -> np.ndarray:
        import torch

        with torch.inference_mode():
            return torch.sigmoid(self.net(_to_tensor(bgr)))[0, 0].numpy()

    def __call__(self, bgr: np.ndarray) -> list[Detection]:
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError("expected a BGR uint8 image (H, W, 3)")
        hm = self.heatmap(bgr)
        k = int(np.argmax(hm))
        score = float(hm.flat[k])
        if score < self.threshold:
            return []
        cv, cu = divmod(k, hm.shape[1])
        u_cell, v_cell = STRIDE * cu + 1.5, STRIDE * cv + 1.5  # the cell's centre, px
        half = 6  # the refinement window: the cell and its neighbours, and a ball's radius around them
        refined = orange_centroid(bgr, int(u_cell - half), int(u_cell + half + 1), int(v_cell - half),
                                  int(v_cell + half + 1))
        if refined is None:
            return []
        u, v, r = refined
        return [Detection(u, v, r, score)]
