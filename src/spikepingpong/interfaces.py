"""The interfaces the controller is written against (DESIGN §10, the bottom layer with constants).

The controller sees the world only through these: `Frame`s, handed over by a `Camera` once they have
arrived (the runtime loop reads the camera and passes each frame on), and an `Arm` (control/arm.py:
joint state in, safe joint commands out, and the arm's clock, `Arm.now`). The simulated world, the
fake EGM controller and the real hardware each provide them; the controller never imports `sim`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Frame:
    """One RGB-D frame: bgr (H, W, 3) uint8 in OpenCV's channel order, depth (H, W) float32 m along the
    optical axis, aligned to the colour image, the time its exposure was centred on and the time it
    arrived (s, on the session's clock)."""

    bgr: np.ndarray
    depth: np.ndarray
    t_exposure: float
    t_arrival: float


class Camera(Protocol):
    """An RGB-D camera: `read(now)` returns the frames that have arrived by `now` (s), oldest first,
    without blocking; each frame is handed over once. `K` is the 3 x 3 intrinsic matrix (px)."""

    K: np.ndarray

    def read(self, now: float) -> list[Frame]: ...
