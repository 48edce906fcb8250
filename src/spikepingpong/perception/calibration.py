"""World <- camera extrinsics from the ArUco board on the table (markers.py), and the intrinsics file.

Markers are found with cv2.aruco (corners refined to sub-pixel), every corner of every known marker
goes into one solvePnP (iterative, from the IPPE solution of the best marker), and the result is
T_world_cam. The same code runs on rendered and on real images.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spikepingpong import markers as M


class CalibrationError(ValueError):
    """An image or intrinsics file that cannot be calibrated from, with the reason."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: K (3, 3) px and distortion coefficients (OpenCV order), image size."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int

    @staticmethod
    def load(path: Path | str) -> Intrinsics:
        """From JSON: {"fx", "fy", "cx", "cy", "width", "height", optional "dist": [k1, k2, p1, p2, k3]}."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            K = np.array([[float(d["fx"]), 0.0, float(d["cx"])], [0.0, float(d["fy"]), float(d["cy"])],
                          [0.0, 0.0, 1.0]])
            dist = np.array(d.get("dist", [0.0] * 5), float)
            return Intrinsics(K, dist, int(d["width"]), int(d["height"]))
        except FileNotFoundError:
            raise CalibrationError(f"{path}: no such intrinsics file") from None
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: expected JSON with fx, fy, cx, cy, width, height ({exc})") from None

    def save(self, path: Path | str) -> None:
        from spikepingpong.atomic import atomic_write_json

        atomic_write_json(path, {"fx": self.K[0, 0], "fy": self.K[1, 1], "cx": self.K[0, 2], "cy": self.K[1, 2],
                                 "width": self.width, "height": self.height, "dist": self.dist.tolist()})


@dataclass(frozen=True)
class Extrinsics:
    T_world_cam: np.ndarray
    markers_used: list[int]
    rms_px: float
    marker_rms_px: dict[int, float] | None = None  # each marker's own reprojection error
    markers_missing: list[int] | None = None  # the board's markers that were not detected in the image


def refine_corners(grey: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Corners (4, 2) as the intersections of the marker's four outer edges, each edge a straight line
    fitted to where the intensity crosses halfway from the black border to the white margin.

    OpenCV's refinements leave 0.5-0.8 px mean errors (up to 2.7 px) on small rendered markers; the
    edges use every pixel along the border, not the few next to the corner.
    """
    from scipy.ndimage import map_coordinates

    g = grey.astype(float)
    centre = corners.mean(0)
    lines = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        t = (b - a) / np.linalg.norm(b - a)
        n = np.array([-t[1], t[0]])
        if (0.5 * (a + b) - centre) @ n < 0:
            n = -n
        length = np.linalg.norm(b - a)
        along = np.linspace(0.15, 0.85, max(6, int(length)))
        steps = np.linspace(-3.0, 3.0, 49)
        pts = a + along[:, None] * (b - a)
        xy = pts[:, None, :] + steps[None, :, None] * n
        prof = map_coordinates(g, [xy[..., 1].ravel(), xy[..., 0].ravel()], order=1, mode="nearest")
        prof = prof.reshape(xy.shape[:2])
        edge = []
        for i in range(len(pts)):
            lo, hi = prof[i, :12].mean(), prof[i, -12:].mean()  # black inside, white outside
            if hi - lo < 40:
                continue
            half = 0.5 * (lo + hi)
            up = np.flatnonzero((prof[i, :-1] < half) & (prof[i, 1:] >= half))
            if up.size == 0:
                continue
            j = up[np.argmin(np.abs(steps[up]))]
            f = (half - prof[i, j]) / (prof[i, j + 1] - prof[i, j])
            edge.append(pts[i] + (steps[j] + f * (steps[j + 1] - steps[j])) * n)
        if len(edge) < 4:
            return corners
        e = np.array(edge)
        m = e.mean(0)
        _, _, vt = np.linalg.svd(e - m)
        lines.append((m, vt[0]))
    out = np.empty((4, 2))
    for k in range(4):
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        A = np.column_stack([d1, -d2])
        if abs(np.linalg.det(A)) < 1e-9:
            return corners
        s1, _ = np.linalg.solve(A, p2 - p1)
        out[k] = p1 + s1 * d1
    return out if np.all(np.linalg.norm(out - corners, axis=1) < 3.0) else corners


def detect_markers(image: np.ndarray) -> dict[int, np.ndarray]:
    """{marker id: corners (4, 2) px} of the board's markers found in a BGR or grey image."""
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    detector = cv2.aruco.ArucoDetector(M.aruco_dictionary(), params)
    corners, ids, _ = detector.detectMarkers(grey)
    if ids is None:
        return {}
    return {int(i): refine_corners(grey, c.reshape(4, 2).astype(float))
            for i, c in zip(ids.ravel(), corners, strict=True) if int(i) in M.MARKERS}


def calibrate_extrinsics(image: np.ndarray, intr: Intrinsics, min_markers: int = 2) -> Extrinsics:
    """T_world_cam from one image of the board; raises CalibrationError when too few markers show."""
    import cv2

    if image is None or image.size == 0:
        raise CalibrationError("empty image")
    found = detect_markers(image)
    if len(found) < min_markers:
        raise CalibrationError(f"found {len(found)} of the board's markers (ids {sorted(found)}); "
                               f"need at least {min_markers}")
    ids = sorted(found)
    obj = np.concatenate([M.marker_corners(i) for i in ids]).astype(np.float64)
    img = np.concatenate([found[i] for i in ids]).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, intr.K, intr.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise CalibrationError("solvePnP found no pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, intr.K, intr.dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, intr.K, intr.dist)
    sq = np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1)
    rms = float(np.sqrt(np.mean(sq)))
    per = {i: float(np.sqrt(np.mean(sq[4 * k:4 * k + 4]))) for k, i in enumerate(ids)}
    R, _ = cv2.Rodrigues(rvec)
    T_cam_world = np.eye(4)
    T_cam_world[:3, :3], T_cam_world[:3, 3] = R, tvec.ravel()
    return Extrinsics(np.linalg.inv(T_cam_world), ids, rms, per, sorted(set(M.MARKERS) - set(ids)))


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error deg) between two poses."""
    dp = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    angle = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))))
    return dp, angle


def pixel_to_world(u: float, v: float, depth_m: float, intr: Intrinsics, T_world_cam: np.ndarray) -> np.ndarray:
    """A pixel (u, v) with its depth along the optical axis (m) to a world point (3,)."""
    ray = np.linalg.solve(intr.K, np.array([u, v, 1.0]))
    return T_world_cam[:3, :3] @ (ray * depth_m) + T_world_cam[:3, 3]


def robust_depth(depth: np.ndarray, u: float, v: float, radius_px: float) -> float:
    """The median valid depth (m) over the ball's pixels (a disc of radius_px at (u, v)); NaN if none."""
    h, w = depth.shape
    r = max(1.0, 0.8 * radius_px)  # stay inside the ball's outline
    u0, u1 = int(max(0, np.floor(u - r))), int(min(w, np.ceil(u + r) + 1))
    v0, v1 = int(max(0, np.floor(v - r))), int(min(h, np.ceil(v + r) + 1))
    if u0 >= u1 or v0 >= v1:
        return float("nan")
    vv, uu = np.mgrid[v0:v1, u0:u1]
    patch = depth[v0:v1, u0:u1][(uu - u) ** 2 + (vv - v) ** 2 <= r * r]
    patch = patch[np.isfinite(patch) & (patch > 0)]
    return float(np.median(patch)) if patch.size else float("nan")
