"""`spikepingpong bench detection`: ball detectors on rendered frames unseen in any tuning.

2,000 frames from the D455-like camera with the ball somewhere over the robot's half: motion blur
(0-10 m/s over a 1-8 ms exposure), lighting from 0.6x to 1.3x with an offset, and in a fifth of the
frames 10-50 % of the ball's width hidden behind a grey occluder; plus 500 frames with no ball for false
positives. The truth is the ball centre's projection at mid-exposure. Rates are one core, 640 x 480.
The learned detector is the shipped model (trained on other seeds); torch runs on one thread.
"""

from __future__ import annotations

import time

import numpy as np

from spikepingpong.sim.camera import CameraConfig, RgbdCamera

TARGETS = {"recall": 0.995, "median_px": 0.5, "classical_fps": 300.0, "learned_fps": 150.0}


def frames(n: int, n_empty: int, seed: int = 0):
    """Yield (bgr, truth (u, v) or None) for n frames with a ball and n_empty without."""
    rng = np.random.default_rng(seed)
    cam = RgbdCamera(CameraConfig(drop_probability=0.0), rng=rng)
    static = cam.render_static()
    for k in range(n + n_empty):
        has_ball = k < n
        gain, offset = rng.uniform(0.6, 1.3), rng.uniform(-15, 15)
        lit = (np.clip(static[0] * gain + offset, 0, 255), static[1])
        balls, truth = None, None
        if has_ball:
            p = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-1.3, -0.2), rng.uniform(0.03, 0.45)])
            v = rng.normal(size=3)
            v *= rng.uniform(0, 10) / np.linalg.norm(v)
            exposure = rng.uniform(0.001, 0.008)
            balls = p + np.outer((np.arange(7) + 0.5) / 7 - 0.5, v * exposure)
            u, vv, _ = cam.project(p)
            truth = (u, vv)
        rgb, _ = cam.render(balls, static=lit)
        rgb = rgb.copy()
        if has_ball and rng.random() < 0.2:  # a grey occluder over part of the ball
            r = cam.config.f_px * 0.02 / cam.project(p)[2]
            side = rng.integers(4)
            cut = rng.uniform(0.1, 0.5) * r  # hides 10-50 % of its diameter
            u0, v0 = int(truth[0]), int(truth[1])
            lo_u, hi_u, lo_v, hi_v = u0 - 30, u0 + 30, v0 - 30, v0 + 30
            if side == 0:
                lo_u = int(truth[0] + r - 2 * cut)
            elif side == 1:
                hi_u = int(truth[0] - r + 2 * cut)
            elif side == 2:
                lo_v = int(truth[1] + r - 2 * cut)
            else:
                hi_v = int(truth[1] - r + 2 * cut)
            rgb[max(0, lo_v):max(0, hi_v), max(0, lo_u):max(0, hi_u)] = 120
        yield rgb[..., ::-1].copy(), truth


def _measure(det, n: int, n_empty: int, seed: int) -> dict:
    errors, found, false_pos, images = [], 0, 0, []
    for bgr, truth in frames(n, n_empty, seed):
        d = det(bgr)
        if truth is None:
            false_pos += int(bool(d))
            continue
        if len(images) < 300:
            images.append(bgr)
        if d:
            e = min(np.hypot(x.u - truth[0], x.v - truth[1]) for x in d)
            if e < 5.0:
                found += 1
                errors.append(e)
    t0 = time.perf_counter()
    for img in images:
        det(img)
    fps = len(images) / (time.perf_counter() - t0)
    return {"recall": found / n, "median_px": float(np.median(errors)), "p95_px": float(np.percentile(errors, 95)),
            "fps": fps, "false_positive_frames": false_pos, "empty_frames": n_empty}


def run(n: int = 2000, n_empty: int = 500, seed: int = 2027) -> dict:
    import torch

    from spikepingpong.perception.detect import ClassicalDetector
    from spikepingpong.perception.learned import LearnedDetector

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        learned = _measure(LearnedDetector(), n, n_empty, seed)
    finally:
        torch.set_num_threads(threads)
    return {"classical": _measure(ClassicalDetector(), n, n_empty, seed), "learned": learned, "frames": n,
            "targets": TARGETS}


def rows(r: dict) -> list[tuple[str, str, str]]:
    out = []
    for name, fps_target in (("classical", 300), ("learned", 150)):
        c = r[name]
        out += [(f"{name}: recall", f"{100 * c['recall']:.2f} % of {r['frames']}", "target >= 99.5 %"),
                (f"{name}: median centre error", f"{c['median_px']:.3f} px (p95 {c['p95_px']:.2f})",
                 "target <= 0.5 px"),
                (f"{name}: rate, one core, 640 x 480", f"{c['fps']:.0f} fps", f"target >= {fps_target} fps"),
                (f"{name}: false positives", f"{c['false_positive_frames']} of {c['empty_frames']} empty frames", "")]
    return out
