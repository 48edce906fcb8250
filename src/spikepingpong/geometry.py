"""Small rigid-body helpers shared by every layer: rotations, homogeneous transforms, camera poses."""

from __future__ import annotations

import math

import numpy as np


def rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis by angle (rad), Rodrigues' formula."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    t = 1.0 - c
    return np.array([[c + x * x * t, x * y * t - z * s, x * z * t + y * s],
                     [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
                     [z * x * t - y * s, z * y * t + x * s, c + z * z * t]])


def transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The 4x4 homogeneous transform of rotation R (3, 3) and translation p (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam of a camera at `eye` looking at `target`, OpenCV axes (x right, y down, z forward),
    the image's up towards `up`."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight along `up`
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return transform(np.column_stack([x, np.cross(z, x), z]), eye)
