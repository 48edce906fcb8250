"""Ball detection in colour images: image -> ball centre (px), radius (px), score; and the 3-D point.

The classical detector: the ball's orange in HSV (OpenCV hue 5-30 of 180, saturation and value above
60: a ball smeared over an 8 cm streak by blur is half table-blue, saturation ~110), a 2x2 opening,
contours, and a circularity check on blobs of 20 px or more (4 pi A / P^2 > 0.35: blur stretches a
fast ball into a patchy stadium; a smaller blob's contour is too coarse to judge). Its centre is the
centroid of an "orange-ness" weight (R - B, clipped) over the blob: anti-aliased edge pixels weigh
by how much ball they hold, so the centre is sub-pixel. Several candidates are returned best first;
none when nothing qualifies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C
from spikepingpong.perception.calibration import Intrinsics, pixel_to_world, robust_depth

# A sphere's visible surface over the inner 80 % of its image radius lies, at the median, 0.825 R in
# front of its centre: sqrt(1 - rho^2) at the median of rho^2 uniform on [0, 0.64].
SURFACE_TO_CENTRE = 0.825 * C.BALL_RADIUS


def orange_centroid(bgr: np.ndarray, u0: int, u1: int, v0: int, v1: int) -> tuple[float, float, float] | None:
    """(u, v, radius px) of the orange-ness-weighted centroid over the window [u0, u1) x [v0, v1).

    The weight (R - B - 60) / 150, clipped to [0, 1], is about the share of ball in a pixel, so
    anti-aliased and blurred edge pixels count by how much ball they hold: the centre is sub-pixel.
    None when the window holds (almost) no orange.
    """
    h, w = bgr.shape[:2]
    u0, u1, v0, v1 = max(0, u0), min(w, u1), max(0, v0), min(h, v1)
    patch = bgr[v0:v1, u0:u1].astype(np.float32)
    wgt = np.clip((patch[..., 2] - patch[..., 0] - 60.0) / 150.0, 0.0, 1.0)
    total = float(wgt.sum())
    if total <= 0.5:
        return None
    vv, uu = np.mgrid[v0:v1, u0:u1]
    return float((wgt * uu).sum() / total), float((wgt * vv).sum() / total), float(np.sqrt(total / np.pi))


@dataclass(frozen=True)
class Detection:
    u: float
    v: float
    radius: float
    score: float


class ClassicalDetector:
    def __init__(self, hue=(5, 30), min_sat: int = 60, min_val: int = 60, min_box: int = 4,
                 circularity: float = 0.35, circularity_min_area: float = 20.0, min_radius_px: float = 1.0):
        self.hue, self.min_sat, self.min_val = hue, min_sat, min_val
        self.min_box, self.circularity = min_box, circularity
        self.circularity_min_area, self.min_radius_px = circularity_min_area, min_radius_px

    def __call__(self, bgr: np.ndarray) -> list[Detection]:
        import cv2

        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError("expected a BGR uint8 image (H, W, 3)")
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, (self.hue[0], self.min_sat, self.min_val), (self.hue[1], 255, 255))
        # a 2 x 2 opening removes single-pixel noise but keeps a ball of ~2.5 px radius at 2.8 m whole
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        out = []
        for cnt in contours:
            x, y, w, h = cv2.boundingRect(cnt)
            if w * h < self.min_box:
                continue
            area = cv2.contourArea(cnt)
            per = cv2.arcLength(cnt, True)
            # a contour's perimeter says little about a blob of a few pixels: judge the shape of larger ones
            circ = 4 * np.pi * area / (per * per) if per > 0 else 1.0
            if area >= self.circularity_min_area and circ < self.circularity:
                continue
            found = orange_centroid(bgr, x - 2, x + w + 2, y - 2, y + h + 2)
            if found is None or found[2] < self.min_radius_px:
                continue
            u, v, radius = found
            out.append(Detection(u, v, radius, float(min(circ, 1.0) * min(1.0, np.pi * radius * radius / 30.0))))
        return sorted(out, key=lambda d: -d.score)


def locate(det: Detection, depth: np.ndarray, intr: Intrinsics, T_world_cam: np.ndarray) -> np.ndarray | None:
    """The ball's centre in the world (3,) m from a detection and the aligned depth image; None when the
    depth over the ball's pixels is missing (NaN or 0 everywhere)."""
    z_surface = robust_depth(depth, det.u, det.v, det.radius)
    if not np.isfinite(z_surface):
        return None
    ray = np.linalg.solve(intr.K, np.array([det.u, det.v, 1.0]))
    # the median surface depth is SURFACE_TO_CENTRE in front of the centre, along the ray
    z_centre = float(z_surface + SURFACE_TO_CENTRE / np.linalg.norm(ray))
    return pixel_to_world(det.u, det.v, z_centre, intr, T_world_cam)
