"""The interfaces the controller is written against (DESIGN §10, the bottom layer with constants).

The controller sees the world only through these: a `Camera` that hands over the frames that have
arrived, an `Arm` (control/arm.py: joint state in, safe joint commands out) and a `Clock`. The
simulated world, the fake EGM controller and the real hardware each provide them; the controller
never imports `sim`.
"""

from __future__ import annotations

import time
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


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on the session's clock."""
        ...


class SimClock:
    """Simulated time, moved on by whoever owns the loop (faster than real time)."""

    def __init__(self, t0: float = 0.0):
        self.t = float(t0)

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class WallClock:
    """The wall clock (monotonic), counted from `t0` (a `time.monotonic()` reading)."""

    def __init__(self, t0: float | None = None):
        self.t0 = time.monotonic() if t0 is None else float(t0)

    def now(self) -> float:
        return time.monotonic() - self.t0
