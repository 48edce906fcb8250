"""Contact measurement from a spike recording: the paper's pipeline (DESIGN §6), made geometric.

1. Reconstruct colour frames: TFP over 2*half+1 ticks, bggr demosaicing, a light Gaussian smoothing (float32).
2. The paddle: pixels within `tolerance` of RGB (65, 31, 31) (and nearer it than the ball's colour),
   5x5 opening then closing, the largest connected component, its holes filled; its minimum-area
   rectangle (and ellipse) give the blade's centre, axes and tilt.
3. Millimetres per pixel from the 150 mm blade: its long side, the median over frames.
4. The ball: a hole in the paddle mask, else by colour RGB (79, 58, 34); circularity > 0.6; within
   20 px of the blade's edge.
5. The contact frame: the ball's track relative to the blade is fitted with two straight segments
   that meet; their meeting point is the contact, to a fraction of a tick.
6. The offset in paddle coordinates (x right, y up as seen looking at the face), in mm.

Step 6 needs more than a scale when the camera is not square to the face, as it must not be: seen
square-on, the ball's bounce runs along the line of sight and the track shows no turn. So the blade's
3-D pose is recovered from its outline with the camera's intrinsics: the image of a circle of known
radius under perspective, fitted by least squares (Sampson distance) to the outline, away from where
the ball hides it. A circle's image leaves two mirror poses; the right one is the one whose normal
projects the way the ball's track opens (a ball bounces back off the face). The handle (the wooden
strip along paddle +y) fixes the in-plane turn. The ball's centre is on the ray through its image,
one radius in front of the face; the contact point is one radius behind it. A contact that cannot be
measured (no paddle, no ball in enough frames, no turn in the track) is reported with its reason and
never guessed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.spike.reconstruct import TfpFrames, demosaic
from spikepingpong.spike.scene import BALL_RGB, HANDLE_RGB, PADDLE_RGB

KERNEL5 = np.ones((5, 5), np.uint8)


@dataclass(frozen=True)
class MeasureConfig:
    half_window: int = 8  # ticks each side of a TFP frame
    # ticks between analysed frames (each integrates 2 half_window + 1 ticks, so neighbours share most of theirs):
    # 3 measured every contact 2 did, 0.23 / 0.30 mm MAE lateral / vertical against 0.22 / 0.29 on 345 contacts
    # (camera model 267, rendered 78; System 1, fixed stroke), in 0.72x the time
    step: int = 3
    smooth_sigma_px: float = 1.5
    paddle_rgb: tuple[int, int, int] = PADDLE_RGB
    ball_rgb: tuple[int, int, int] = BALL_RGB
    handle_rgb: tuple[int, int, int] = HANDLE_RGB
    tolerance: float = 45.0  # max |channel difference| to a reference colour
    circularity_min: float = 0.6
    edge_px: float = 20.0
    paddle_mm: float = 1000 * C.PADDLE_DIAMETER
    ball_radius_m: float = C.BALL_RADIUS
    min_frames: int = 6
    # the frames reconstructed, smoothed and labelled in float32 (the colour labels compare in float32 either
    # way): about half the reconstruction's time; False: in float64, as tfp gives them
    float32: bool = True


@dataclass
class FrameFeatures:
    """What one reconstructed frame shows, in pixel coordinates (u right, v down)."""

    tick: float
    outline: np.ndarray  # (m, 2) blade contour points not hidden by the ball
    long_px: float
    short_px: float
    centre: np.ndarray  # (2,) the fitted ellipse's centre
    minor_dir: np.ndarray  # (2,) unit direction of the ellipse's minor axis (u, v)
    handle: np.ndarray | None  # (2,) centroid of the handle blob
    ball: np.ndarray | None  # (2,) centroid of the ball
    ball_radius_px: float
    ball_source: str | None


@dataclass
class ContactMeasurement:
    ok: bool
    reason: str | None = None
    offset_mm: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    contact_tick: float = float("nan")
    confidence: float = 0.0
    mm_per_px: float = float("nan")
    tilt_deg: float = float("nan")
    frames: int = 0


def _labels_reference(rgb: np.ndarray, cfg: MeasureConfig) -> dict[str, np.ndarray]:
    """Masks (uint8) of the pixels within `tolerance` of each reference colour and nearest to it (NumPy:
    the obviously correct version `_labels` is tested against)."""
    names = ("paddle", "ball", "handle")
    refs = np.array([cfg.paddle_rgb, cfg.ball_rgb, cfg.handle_rgb], np.float32)
    img = rgb.astype(np.float32)
    dist = np.stack([np.abs(img - ref).max(axis=-1) for ref in refs])
    nearest = np.argmin(dist, axis=0)
    close = dist.min(axis=0) <= cfg.tolerance
    return {k: ((nearest == i) & close).astype(np.uint8) for i, k in enumerate(names)}


@njit(cache=True)
def _labels_kernel(rgb, refs, tolerance, out):
    """out[k] = 1 where reference k is the nearest colour (max |channel difference|, first on ties) and
    within tolerance. rgb (H, W, 3) of any numeric type, refs (3, 3) float32, out (3, H, W) uint8 zeroed.
    The differences in float32, as the reference takes them."""
    h, w = rgb.shape[0], rgb.shape[1]
    for i in range(h):
        for j in range(w):
            r0, r1, r2 = np.float32(rgb[i, j, 0]), np.float32(rgb[i, j, 1]), np.float32(rgb[i, j, 2])
            if r0 != r0 or r1 != r1 or r2 != r2:  # the reference's comparisons with NaN are false: no label
                continue
            best, which = np.float32(np.inf), 0
            for k in range(3):
                d = max(abs(r0 - refs[k, 0]), abs(r1 - refs[k, 1]), abs(r2 - refs[k, 2]))
                if d < best:
                    best, which = d, k
            if best <= tolerance:
                out[which, i, j] = 1


def _labels(rgb: np.ndarray, cfg: MeasureConfig) -> dict[str, np.ndarray]:
    """Masks (uint8) of the pixels within `tolerance` of each reference colour and nearest to it
    (compiled: 30x the NumPy version, which ran on every one of ~90 frames a contact)."""
    refs = np.array([cfg.paddle_rgb, cfg.ball_rgb, cfg.handle_rgb], np.float32)
    out = np.zeros((3, rgb.shape[0], rgb.shape[1]), np.uint8)
    _labels_kernel(np.ascontiguousarray(rgb), refs, np.float32(cfg.tolerance), out)
    return {"paddle": out[0], "ball": out[1], "handle": out[2]}


def _largest(mask: np.ndarray) -> np.ndarray | None:
    # 16-bit labels where they cannot overflow (an 8-connected component needs a pixel of gap all round, so an
    # image holds at most ceil(h / 2) ceil(w / 2) of them): the same labels in about 0.65x the time
    h, w = mask.shape[:2]
    ltype = cv2.CV_16U if ((h + 1) // 2) * ((w + 1) // 2) < 65535 else cv2.CV_32S
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=ltype)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return (lab == k).astype(np.uint8)


def _circular_components(mask: np.ndarray, min_circ: float, min_area: float):
    """(centroid (u, v), area, circularity) of each component with circularity above min_circ."""
    out = []
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    for cnt in contours:
        area = cv2.contourArea(cnt)
        per = cv2.arcLength(cnt, True)
        if area < min_area or per <= 0:
            continue
        circ = 4 * np.pi * area / (per * per)
        if circ > min_circ:
            m = cv2.moments(cnt)
            out.append((np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]]), area, circ))
    return out


class BladeAndBall(NamedTuple):
    """Steps 2 and 4 on one frame: the colour labels, the blade's mask, its outer contour and the blade filled,
    the long side of its minimum-area rectangle (px), the ball's centroid (2,) or None, its radius (px) and
    where it was found ("hole" or "colour")."""

    labels: dict[str, np.ndarray]
    blade: np.ndarray
    outer: np.ndarray
    filled: np.ndarray
    long_px: float
    ball: np.ndarray | None
    ball_radius_px: float
    source: str


def _blade_and_ball(rgb: np.ndarray, cfg: MeasureConfig) -> BladeAndBall | None:
    """Steps 2 and 4 on one reconstructed frame (`BladeAndBall`); None when the paddle is not found."""
    lab = _labels(rgb, cfg)
    paddle = cv2.morphologyEx(lab["paddle"], cv2.MORPH_OPEN, KERNEL5)
    paddle = cv2.morphologyEx(paddle, cv2.MORPH_CLOSE, KERNEL5)
    blade = _largest(paddle)
    if blade is None:
        return None
    contours, _ = cv2.findContours(blade, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outer = max(contours, key=cv2.contourArea)
    if len(outer) < 20:
        return None
    filled = np.zeros_like(blade)
    cv2.drawContours(filled, [outer], -1, 1, thickness=-1)
    (_, _), (rw, rh), _ = cv2.minAreaRect(outer)  # the paper's rectangle: the blade's extent
    # the ball: a hole in the paddle mask first, else by colour near the blade's edge
    approx_r = 0.5 * max(rw, rh) * cfg.ball_radius_m * 1000 / (cfg.paddle_mm / 2)
    min_area = 0.3 * np.pi * approx_r**2
    holes = (filled & (1 - blade)).astype(np.uint8)
    holes = cv2.morphologyEx(holes, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    found = _circular_components(holes, cfg.circularity_min, min_area)
    source = "hole"
    if not found:
        bmask = cv2.morphologyEx(lab["ball"], cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        found = _circular_components(bmask, cfg.circularity_min, min_area)
        source = "colour"
        if found:
            dist = cv2.distanceTransform((1 - filled).astype(np.uint8), cv2.DIST_L2, 5)
            h, w = dist.shape

            def near_edge(f) -> bool:
                u, v = int(np.clip(round(f[0][0]), 0, w - 1)), int(np.clip(round(f[0][1]), 0, h - 1))
                return dist[v, u] <= cfg.edge_px + np.sqrt(f[1] / np.pi)

            found = [f for f in found if near_edge(f)]
    ball, ball_r = None, float("nan")
    if found:
        best = max(found, key=lambda f: f[1])
        ball, ball_r = best[0], float(np.sqrt(best[1] / np.pi))
    return BladeAndBall(lab, blade, outer, filled, float(max(rw, rh)), ball, ball_r, source)


def analyse_frame(rgb: np.ndarray, tick: float, cfg: MeasureConfig) -> FrameFeatures | None:
    """Steps 2-4 on one reconstructed frame, the blade's outline to the sub-pixel edge; None when the paddle
    is not found or too little of its outline is seen."""
    found = _blade_and_ball(rgb, cfg)
    if found is None:
        return None
    lab, blade, outer, filled, _, ball, ball_r, source = found
    # the handle: the largest handle-coloured blob next to the blade
    handle = None
    near = cv2.dilate(filled, np.ones((9, 9), np.uint8))
    hmask = _largest(cv2.morphologyEx(lab["handle"], cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)))
    if hmask is not None and (hmask & near).any():
        m = cv2.moments(hmask, binaryImage=True)
        if m["m00"] > 0:
            handle = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    # the outline, less the stretches the ball and the handle hide, moved to the sub-pixel edge
    pts = outer[:, 0, :].astype(float)
    keep = np.ones(len(pts), bool)
    if ball is not None:
        keep &= np.hypot(*(pts - ball).T) > ball_r + 3.0
    if hmask is not None:
        hdist = cv2.distanceTransform((1 - hmask).astype(np.uint8), cv2.DIST_L2, 3)
        keep &= hdist[pts[:, 1].astype(int), pts[:, 0].astype(int)] > 4.0
    pts = pts[keep]
    if len(pts) < 20:
        return None
    (ecx, ecy), _, _ = cv2.fitEllipse(pts.astype(np.float32))
    pts = _subpixel_edge(rgb, blade, filled, pts, np.array([ecx, ecy]))
    if len(pts) < 20:
        return None
    (ecx, ecy), axes, angle = cv2.fitEllipse(pts.astype(np.float32))
    a = np.radians(angle)  # the direction of the ellipse's first axis (axes[0]), image coordinates
    first = np.array([np.cos(a), np.sin(a)])
    minor = first if axes[0] <= axes[1] else np.array([-first[1], first[0]])
    return FrameFeatures(tick, pts, float(max(axes)), float(min(axes)), np.array([ecx, ecy]), minor, handle, ball,
                         ball_r, source if ball is not None else None)


def _subpixel_edge(rgb: np.ndarray, blade: np.ndarray, filled: np.ndarray, pts: np.ndarray,
                   centre: np.ndarray) -> np.ndarray:
    """Move outline points to where the blade's share of the colour crosses one half.

    A pixel on the edge mixes the blade's colour and the background's; the share of the blade,
    alpha = ((c - bg) . (p - bg)) / |p - bg|^2, falls through 0.5 exactly at the edge of a symmetric
    blur, whereas a colour-tolerance mask stops short of it. Both colours are measured in the frame.
    """
    inner = cv2.erode(blade, KERNEL5)
    outside = cv2.dilate(filled, np.ones((15, 15), np.uint8)).astype(bool)
    ring = outside & ~cv2.dilate(filled, np.ones((7, 7), np.uint8)).astype(bool)
    if inner.sum() < 20 or ring.sum() < 20:
        return pts
    p_col = np.median(rgb[inner.astype(bool)], axis=0)
    bg = np.median(rgb[ring], axis=0)
    span = p_col - bg
    if span @ span < 100.0:
        return pts
    u = pts - centre
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    steps = np.linspace(-3.0, 3.0, 25)
    xs = (pts[:, None, 0] + steps[None] * u[:, None, 0]).astype(np.float32)
    ys = (pts[:, None, 1] + steps[None] * u[:, None, 1]).astype(np.float32)
    # alpha only where the samples fall (their box and a pixel's margin for the bilinear weights, clipped
    # to the frame): the same values remap reads from the whole frame, the replicated border included
    h, w = rgb.shape[:2]
    u0, v0 = max(int(np.floor(xs.min())) - 2, 0), max(int(np.floor(ys.min())) - 2, 0)
    u1, v1 = min(int(np.ceil(xs.max())) + 3, w), min(int(np.ceil(ys.max())) + 3, h)
    if u0 >= u1 or v0 >= v1:
        return pts
    crop = rgb[v0:v1, u0:u1]  # the dot product written out: each pixel's value whatever the crop's size
    alpha = (((crop[..., 0] - bg[0]) * span[0] + (crop[..., 1] - bg[1]) * span[1] + (crop[..., 2] - bg[2]) * span[2])
             / (span @ span)).astype(np.float32)
    a = cv2.remap(alpha, xs - np.float32(u0), ys - np.float32(v0), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    # along each point's line, the first step where alpha falls through one half
    above = a >= 0.5
    cross = above[:, :-1] & ~above[:, 1:]
    has = cross.any(axis=1)
    if not has.any():
        return pts
    rows = np.flatnonzero(has)
    k = cross[rows].argmax(axis=1)
    ak, ak1 = a[rows, k], a[rows, k + 1]
    f = (ak - 0.5) / (ak - ak1)
    return pts[rows] + (steps[k] + f * (steps[k + 1] - steps[k]))[:, None] * u[rows]


def _circle_conic(K: np.ndarray, centre: np.ndarray, normal: np.ndarray, radius: float) -> np.ndarray:
    """The image conic (3x3) of a 3-D circle (camera frame) through intrinsics K."""
    nx, ny, nz = float(normal[0]), float(normal[1]), float(normal[2])
    # a = normal x (1, 0, 0), or x (0, 1, 0) near the x axis; b = normal x a (np.cross written out: it
    # costs more than the rest of the conic in the pose fit's hundreds of calls)
    ax, ay, az = (0.0, nz, -ny) if abs(nx) < 0.9 else (-nz, 0.0, nx)
    s = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax * s, ay * s, az * s
    H = K @ np.array([[ax, ny * az - nz * ay, centre[0]],
                      [ay, nz * ax - nx * az, centre[1]],
                      [az, nx * ay - ny * ax, centre[2]]])
    Hi = np.linalg.inv(H)
    return Hi.T @ np.diag([1.0, 1.0, -radius * radius]) @ Hi


def _normal_from_angles(x: np.ndarray) -> np.ndarray:
    el, az = x
    return np.array([np.sin(el) * np.cos(az), np.sin(el) * np.sin(az), -np.cos(el)])


def fit_disc_pose(points: np.ndarray, K: np.ndarray, radius: float, guess_centre: np.ndarray,
                  guess_normal: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(centre (3,) m, unit normal (3,) towards the camera, rms px) of a disc whose outline is `points`."""
    from scipy.optimize import least_squares

    ph = np.c_[points, np.ones(len(points))]

    def residual(x: np.ndarray) -> np.ndarray:
        Q = _circle_conic(K, x[:3], _normal_from_angles(x[3:]), radius)
        Qp = ph @ Q
        alg = (Qp * ph).sum(1)
        grad = 2.0 * np.hypot(Qp[:, 0], Qp[:, 1])
        return alg / np.maximum(grad, 1e-12)

    g = guess_normal / np.linalg.norm(guess_normal)
    x0 = np.r_[guess_centre, np.arccos(np.clip(-g[2], -1, 1)), np.arctan2(g[1], g[0])]
    r = least_squares(residual, x0, x_scale=np.r_[0.01, 0.01, 0.05, 0.05, 0.05], method="lm")
    return r.x[:3], _normal_from_angles(r.x[3:]), float(np.sqrt(np.mean(r.fun**2)))


def _two_segment_fit(t: np.ndarray, y: np.ndarray, blur: float
                     ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, float]:
    """Best continuous two-segment line through (t, y (n, 2)): (break t, point, slope before, after, rms).

    Frames within `blur` ticks of a candidate break are left out of its fit: their reconstruction
    window straddles the turn, so their centroids lie inside the V, not on its arms.
    """
    best: tuple[float, float] | None = None  # (break, mean square)
    lo, hi = t[0] + blur, t[-1] - blur
    if hi <= lo:
        lo, hi = t[1], t[-2]
    span = hi - lo
    t = np.ascontiguousarray(t, np.float64)
    y = np.ascontiguousarray(y, np.float64)
    res = np.empty(1)
    for coarse in (True, False):
        if coarse:
            grid = np.linspace(lo, hi, 80)
        elif best is not None:  # refine around the coarse minimum
            grid = np.linspace(max(lo, best[0] - span / 40), min(hi, best[0] + span / 40), 40)
        else:
            break
        k = _break_fits(t, y, grid, float(blur), res)
        if k >= 0 and (best is None or res[0] < best[1]):
            best = (float(grid[k]), float(res[0]))
    if best is None:
        raise ValueError("too few frames on either side of the contact")
    # the chosen break's line again by lstsq, as every break's was before the search was compiled
    tau = best[0]
    keep = np.abs(t - tau) >= blur
    tk = t[keep]
    A = np.c_[np.ones_like(tk), np.minimum(tk - tau, 0.0), np.maximum(tk - tau, 0.0)]
    coef, *_ = np.linalg.lstsq(A, y[keep], rcond=None)
    rms = float(np.sqrt(((A @ coef - y[keep]) ** 2).mean()))
    return tau, coef[0], coef[1], coef[2], rms


@njit(cache=True)
def _break_fits(t, y, grid, blur, out):
    """The index of the break in `grid` whose continuous two-segment line fits (t, y (n, d)) best, in mean
    squared residual, the frames within `blur` of it left out and at least two on either side (-1: none
    has them); out[0] <- that mean square. Each line from its normal equations: the columns 1,
    min(t - tau, 0) and max(t - tau, 0), the last two never both non-zero, so the 3 x 3 system is solved in
    closed form (what lstsq solves, to rounding)."""
    n, d = y.shape
    best_k, best_res = -1, np.inf
    for g in range(grid.size):
        tau = grid[g]
        m, sa, sb, saa, sbb, before, after = 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0
        for i in range(n):
            dt = t[i] - tau
            if abs(dt) < blur:
                continue
            m += 1.0
            if dt < 0:
                sa += dt
                saa += dt * dt
                before += 1
            else:
                sb += dt
                sbb += dt * dt
                if dt > 0:
                    after += 1
        if before < 2 or after < 2:
            continue
        # [[m, sa, sb], [sa, saa, 0], [sb, 0, sbb]] x = [sy, say, sby]: x1 = (say - sa x0) / saa,
        # x2 = (sby - sb x0) / sbb, and m x0 + sa x1 + sb x2 = sy gives x0
        den = m - sa * sa / saa - sb * sb / sbb
        res = 0.0
        for c in range(d):
            sy, say, sby = 0.0, 0.0, 0.0
            for i in range(n):
                dt = t[i] - tau
                if abs(dt) < blur:
                    continue
                sy += y[i, c]
                if dt < 0:
                    say += dt * y[i, c]
                else:
                    sby += dt * y[i, c]
            x0 = (sy - sa * say / saa - sb * sby / sbb) / den
            x1 = (say - sa * x0) / saa
            x2 = (sby - sb * x0) / sbb
            for i in range(n):
                dt = t[i] - tau
                if abs(dt) < blur:
                    continue
                e = x0 + x1 * min(dt, 0.0) + x2 * max(dt, 0.0) - y[i, c]
                res += e * e
        res /= m * d
        if res < best_res:
            best_k, best_res = g, res
    out[0] = best_res
    return best_k


def _ray(K_inv: np.ndarray, uv: np.ndarray) -> np.ndarray:
    d = K_inv @ np.r_[uv, 1.0]
    return d / np.linalg.norm(d)


def _blade_pose(ff: FrameFeatures, K: np.ndarray, radius: float, opening_uv: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """(centre, normal towards the camera) of the blade in one frame, camera frame, m.

    Both mirror poses of the circle's image are fitted; the one whose normal projects the way the
    ball's track opens (it bounces back off the face) is kept, the better fit on a tie.
    """
    K_inv = np.linalg.inv(K)
    c0 = _ray(K_inv, ff.centre) * (K[0, 0] * 2 * radius / ff.long_px)
    view = -c0 / np.linalg.norm(c0)
    tilt = np.arccos(np.clip(ff.short_px / ff.long_px, 0.0, 1.0))
    # the face tilts along the outline's minor axis; its two senses are the two poses
    tilt_dir = np.r_[K_inv[:2, :2] @ ff.minor_dir, 0.0]
    tilt_dir -= view * (tilt_dir @ view)
    tilt_dir /= np.linalg.norm(tilt_dir)
    scored = []
    for sign in (1.0, -1.0):
        c, n, err = fit_disc_pose(ff.outline, K, radius, c0, view * np.cos(tilt) + sign * np.sin(tilt) * tilt_dir)
        n = n if n @ -c > 0 else -n
        tip = c + 0.02 * n
        d_uv = (K @ tip)[:2] / tip[2] - (K @ c)[:2] / c[2]
        scored.append((float(np.sign(d_uv @ opening_uv)), -err, c, n))
    _, _, c, n = max(scored, key=lambda x: (x[0], x[1]))
    return c, n


def _failed(reason: str, frames: int, mm_per_px: float = float("nan")) -> ContactMeasurement:
    return ContactMeasurement(False, reason, frames=frames, mm_per_px=mm_per_px)


def measure_contact(spikes: np.ndarray, f_px: float, principal: tuple[float, float], bayer: bool = True,
                    config: MeasureConfig | None = None) -> ContactMeasurement:
    """Measure the contact offset in a recording (T, H, W) of a ball meeting the paddle.

    f_px and principal (cx, cy) are the spike camera's intrinsics for this region of interest.
    """
    cfg = config or MeasureConfig()

    frame_ticks = range(cfg.half_window, spikes.shape[0] - cfg.half_window, cfg.step)
    windows = TfpFrames(spikes, frame_ticks, cfg.half_window)

    def frame(tick: int) -> np.ndarray:  # step 1
        img = windows(tick, np.float32 if cfg.float32 else np.float64)
        rgb = demosaic(img) if bayer else np.repeat(img[..., None], 3, axis=-1)
        return cv2.GaussianBlur(rgb, (0, 0), cfg.smooth_sigma_px)

    # steps 2-4 on every frame, the blade and the ball only; the blade's outline, to the sub-pixel edge, and the
    # handle are found only on the frames the pose and the paddle's axes are taken from (below)
    found: list[float] = []  # ticks where the paddle was found
    long_px: list[float] = []
    track_ticks: list[float] = []
    track_uv: list[np.ndarray] = []
    for tick in frame_ticks:
        bb = _blade_and_ball(frame(tick), cfg)
        if bb is None:
            continue
        found.append(float(tick))
        long_px.append(bb.long_px)
        if bb.ball is not None:
            track_ticks.append(float(tick))
            track_uv.append(bb.ball)
    if len(found) < cfg.min_frames:
        return _failed(f"the paddle was found in only {len(found)} frames", len(found))
    mm_per_px = cfg.paddle_mm / float(np.median(long_px))  # step 3: the rectangle's long side
    if len(track_ticks) < cfg.min_frames:
        return _failed(f"the ball was found in only {len(track_ticks)} frames", len(found), mm_per_px)
    # step 5: the contact, where the ball's image track turns
    ticks = np.array(track_ticks)
    track = np.array(track_uv)
    try:
        tau, ball_uv, s_before, s_after, rms = _two_segment_fit(ticks, track, cfg.half_window + 1.0)
    except ValueError as exc:
        return _failed(str(exc), len(found), mm_per_px)
    opening = s_after - s_before
    if np.linalg.norm(opening) * (ticks[-1] - ticks[0]) < 2.0:
        return _failed("the ball's track shows no turn: no contact in the window", len(found), mm_per_px)
    # the frames nearest the contact first (the earlier of two as near), analysed whole as they are needed
    order = sorted(found, key=lambda t: abs(t - tau))
    whole: dict[float, FrameFeatures | None] = {}

    def features(tick: float) -> FrameFeatures | None:
        if tick not in whole:
            whole[tick] = analyse_frame(frame(int(tick)), tick, cfg)
        return whole[tick]

    near = []
    for t in order:
        ff = features(t)
        if ff is not None:
            near.append(ff)
            if len(near) == 3:
                break
    if len(near) < 3:  # (the frames the pose is fitted on)
        return _failed(f"the blade's outline was seen in only {len(near)} frames", len(found), mm_per_px)
    hf = next((ff for ff in map(features, order) if ff is not None and ff.handle is not None), None)
    if hf is None:
        return _failed("no handle seen: the paddle's up direction is unknown", len(found), mm_per_px)
    # step 6: the blade's pose at the contact, from the three frames nearest it
    K = np.array([[f_px, 0.0, principal[0]], [0.0, f_px, principal[1]], [0.0, 0.0, 1.0]])
    K_inv = np.linalg.inv(K)
    radius = cfg.paddle_mm / 2000.0
    poses = [_blade_pose(ff, K, radius, opening) for ff in near]
    near_ticks = np.array([ff.tick for ff in near])
    centres = np.array([c for c, _ in poses])
    n = np.mean([nn for _, nn in poses], axis=0)
    n /= np.linalg.norm(n)
    centre = centres.mean(0) if np.ptp(near_ticks) == 0 else np.polyval(np.polyfit(near_ticks, centres, 1), tau)
    # the ball's centre on its ray, one radius in front of the face; the contact one radius behind it
    ray = _ray(K_inv, ball_uv)
    if abs(n @ ray) < 1e-6:
        return _failed("the face is seen edge-on", len(found), mm_per_px)
    contact = ray * ((n @ centre + cfg.ball_radius_m) / (n @ ray)) - cfg.ball_radius_m * n
    # paddle axes: y towards the handle (in the face's plane), x = y x z
    assert hf.handle is not None
    hr = _ray(K_inv, hf.handle)
    y_axis = hr * ((n @ centre) / (n @ hr)) - centre
    y_axis -= (y_axis @ n) * n
    y_axis /= np.linalg.norm(y_axis)
    x_axis = np.cross(y_axis, n)
    d = contact - centre
    offset = 1000.0 * np.array([d @ x_axis, d @ y_axis])
    tilt_deg = float(np.degrees(np.arccos(abs(n @ (-centre / np.linalg.norm(centre))))))
    confidence = float(np.clip(1.0 - rms / 2.0, 0.0, 1.0) * min(1.0, len(track_ticks) / (2 * cfg.min_frames)))
    return ContactMeasurement(True, None, offset, float(tau), confidence, mm_per_px, tilt_deg, len(found))
