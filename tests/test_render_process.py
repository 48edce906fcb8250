"""Frames drawn in a renderer process (sim/render_process.py, the real-time backend's camera)."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong.perception.detect import ClassicalDetector
from spikepingpong.sim.camera import RgbdCamera
from spikepingpong.sim.render_process import SLOTS, AsyncCamera, RenderProcessError


def _ball(t):
    return np.array([0.05 + 0.5 * t, -0.6 - 4.0 * t, 0.25])


def test_a_frame_rendered_elsewhere_shows_the_ball_where_the_camera_would():
    local = RgbdCamera(rng=np.random.default_rng(1))
    cam = AsyncCamera(RgbdCamera(rng=np.random.default_rng(2)), pool_seed=3)
    try:
        frames, in_flight = [], []
        for k in range(12):  # three in flight at a time, collected oldest first, as the loop does
            p = cam.capture(k / 60, _ball)
            if p is not None:
                in_flight.append(p)
            if len(in_flight) == 3:
                frames.append(in_flight.pop(0).result())
        frames += [p.result() for p in in_flight]
        assert len(frames) >= 10
        det = ClassicalDetector()
        for f in frames:
            ref = local.capture(f.t_exposure, _ball)  # in this process, other noise draws
            assert f.bgr.shape == ref.bgr.shape and f.depth.shape == ref.depth.shape
            assert f.t_arrival - f.t_exposure == pytest.approx(local.config.latency_s)
            a, b = det(f.bgr), det(ref.bgr)
            assert a and b and abs(a[0].u - b[0].u) < 0.5 and abs(a[0].v - b[0].v) < 0.5
            assert np.median(np.abs(f.depth - ref.depth)) < 0.02  # the same scene, other noise
        # an episode that ends with frames in flight frees their slots
        for k in range(SLOTS):
            cam.capture(1.0 + k / 60, _ball)
        cam.drain()
        for k in range(SLOTS):  # every slot is free again
            cam.capture(2.0 + k / 60, _ball)
        with pytest.raises(RenderProcessError, match="slots are waiting"):
            for k in range(SLOTS + 1):
                cam.capture(3.0 + k / 60, _ball)
        cam.drain()
    finally:
        cam.close()


def test_a_dead_renderer_is_a_clear_error():
    cam = AsyncCamera(RgbdCamera(rng=np.random.default_rng(0)), pool_seed=0)
    try:
        cam._proc.terminate()
        cam._proc.wait(timeout=5)
        with pytest.raises(RenderProcessError, match="renderer process is gone"):
            p = None
            for k in range(20):  # the first capture that is not a drop
                p = cam.capture(k / 60, _ball)
                if p is not None:
                    p.result()
    finally:
        cam.close()
