"""Rendered frames for judging and training ball detectors, with the truth of where the ball is.

The D455-like camera with the ball somewhere over the robot's half: motion blur (0-10 m/s over a
1-8 ms exposure), lighting from 0.6x to 1.3x with an offset, and in a fifth of the frames 10-50 % of
the ball's width hidden behind a grey occluder; then frames with no ball. The truth is the ball
centre's projection at mid-exposure. Used by `bench detection` and `train detector` (on other seeds).
"""

from __future__ import annotations

import numpy as np

from spikepingpong.sim.camera import CameraConfig, RgbdCamera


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
