"""The rendered RGB-D camera, ArUco calibration, the classical detector and 3-D localisation."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from spikepingpong.cli import main
from spikepingpong.perception.calibration import (
    CalibrationError,
    Intrinsics,
    calibrate_extrinsics,
    pose_error,
    robust_depth,
)
from spikepingpong.perception.detect import ClassicalDetector, Detection, locate
from spikepingpong.sim.camera import CameraConfig, RgbdCamera


def _camera(seed: int, **kw) -> RgbdCamera:
    rng = np.random.default_rng(seed)
    pos = np.array([1.6, -0.85, 1.05]) + rng.normal(0, 0.15, 3)
    target = np.array([0.0, -0.95, 0.0]) + rng.normal(0, 0.1, 3)
    return RgbdCamera(CameraConfig(position=tuple(pos), look_at=tuple(target), **kw), rng=np.random.default_rng(seed))


def _intr(cam: RgbdCamera) -> Intrinsics:
    return Intrinsics(cam.config.K, np.zeros(5), cam.config.width, cam.config.height)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_aruco_calibration_within_3mm_and_0_2deg(seed):
    cam = _camera(seed)
    rgb, _ = cam.render(None, static=cam.render_static(markers=True, supersample=3))
    ext = calibrate_extrinsics(rgb[..., ::-1].copy(), _intr(cam))
    dp, da = pose_error(ext.T_world_cam, cam.T_world_cam)
    assert len(ext.markers_used) >= 4
    assert dp <= 0.003 and da <= 0.2


def test_calibration_refuses_an_image_without_the_board():
    cam = _camera(0)
    rgb, _ = cam.render(None)
    with pytest.raises(CalibrationError, match="markers"):
        calibrate_extrinsics(rgb[..., ::-1].copy(), _intr(cam))


def test_cli_calibrate_and_bad_files(tmp_path, capsys):
    cam = _camera(1)
    rgb, _ = cam.render(None, static=cam.render_static(markers=True, supersample=3))
    cv2.imwrite(str(tmp_path / "board.png"), rgb[..., ::-1])
    _intr(cam).save(tmp_path / "intr.json")
    assert main(["calibrate", str(tmp_path / "board.png"), "--intrinsics", str(tmp_path / "intr.json"),
                 "--json"]) == 0
    T = np.array(json.loads(capsys.readouterr().out)["T_world_cam"])
    assert pose_error(T, cam.T_world_cam)[0] < 0.003
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG not really")
    assert main(["calibrate", str(tmp_path / "corrupt.png"), "--intrinsics", str(tmp_path / "intr.json")]) == 2
    assert main(["calibrate", str(tmp_path / "board.png"), "--intrinsics", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err
    assert "not a readable image" in err and "no such intrinsics file" in err


def test_classical_detector_is_subpixel_and_locates_in_3d():
    cam = _camera(3, drop_probability=0.0)
    det, rng = ClassicalDetector(), np.random.default_rng(4)
    px, mm = [], []
    for _ in range(25):
        p = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-1.3, -0.3), rng.uniform(0.05, 0.4)])
        v = np.array([rng.uniform(-1, 1), -6.0, rng.uniform(-1, 1)])
        frame = cam.capture(2.0, lambda t, p=p, v=v: p + v * (t - 2.0))
        found = det(frame.bgr)
        assert found, "the ball was missed"
        u, vv, _ = cam.project(p)
        px.append(np.hypot(found[0].u - u, found[0].v - vv))
        mm.append(1000 * np.linalg.norm(locate(found[0], frame.depth, _intr(cam), cam.T_world_cam) - p))
    assert np.median(px) < 0.5 and np.median(mm) < 5.0


def test_detector_rules_for_bad_input():
    cam = _camera(5, drop_probability=0.0)
    empty = cam.capture(0.0, lambda t: None)
    assert ClassicalDetector()(empty.bgr) == []  # no ball: no detection
    with pytest.raises(ValueError, match="BGR"):
        ClassicalDetector()(np.zeros((4, 4), np.uint8))
    depth = np.full((20, 20), np.nan, np.float32)
    assert np.isnan(robust_depth(depth, 10, 10, 4))
    assert locate(Detection(10, 10, 4, 1.0), depth, _intr(cam), cam.T_world_cam) is None  # NaN depth
    two = empty.bgr.copy()
    cv2.circle(two, (200, 200), 8, (20, 130, 250), -1)  # BGR orange
    cv2.circle(two, (400, 300), 5, (20, 130, 250), -1)
    found = ClassicalDetector()(two)  # several detections: all reported, the likeliest first
    assert len(found) == 2 and found[0].score >= found[1].score
    assert sorted((round(d.u), round(d.v)) for d in found) == [(200, 200), (400, 300)]


def test_frames_carry_their_times_and_some_drop():
    cam = _camera(6, drop_probability=0.3)
    frames = [cam.capture(k / 60, lambda t: np.array([0.0, -0.8, 0.2])) for k in range(40)]
    kept = [f for f in frames if f is not None]
    assert 10 < len(kept) < 40
    assert all(abs(f.t_arrival - f.t_exposure - cam.config.latency_s) < 1e-12 for f in kept)


def test_landing_camera_reports_the_first_bounce_on_the_opponents_half():
    from spikepingpong.physics import DEFAULT, BallState, EventKind, simulate
    from spikepingpong.sim.landing import LandingCamera

    ret = simulate(BallState([[0.1, -1.5, 0.30]], [[0.2, 5.0, 1.8]], [[0.0, 0.0, 0.0]]), DEFAULT, 1.5)
    rep = LandingCamera(sigma_m=0.002, rng=np.random.default_rng(0)).observe(ret.events)
    first = ret.events.of(EventKind.TABLE)
    assert rep is not None and first.p[0, 1] > 0
    assert np.linalg.norm(rep.xy - first.p[0, :2]) < 0.01 and rep.t_arrival > rep.t_bounce
    short = simulate(BallState([[0.1, -1.5, 0.25]], [[0.0, 2.0, 0.5]], [[0.0, 0.0, 0.0]]), DEFAULT, 1.5)
    assert LandingCamera().observe(short.events) is None  # it bounced on its own side first: no landing


def test_paddle_and_arm_are_drawn_and_hide_the_ball():
    from spikepingpong.control.kinematics import RobotMount, fk_paddle, link_segments
    from spikepingpong.control.strike import READY_Q
    from spikepingpong.sim.camera import Capsule, Disc

    cam = _camera(7, drop_probability=0.0)
    mount = RobotMount()
    T = fk_paddle(READY_Q, mount)
    objects = [Disc(T[:3, 3], T[:3, 2], 0.075)] + [Capsule(a, b, 0.035) for a, b in link_segments(READY_Q, mount)]
    rgb, depth = cam.render(None, objects=objects, noise=False)
    plain, plain_depth = cam.render(None, noise=False)
    u, v, z = cam.project(T[:3, 3])
    assert 0 <= u < 640 and 0 <= v < 480
    assert np.any(rgb[int(v), int(u)] != plain[int(v), int(u)])  # the blade is drawn at its centre
    assert abs(depth[int(v), int(u)] - z) < 0.05 and depth[int(v), int(u)] < plain_depth[int(v), int(u)]
    behind = T[:3, 3] - 0.1 * (T[:3, 3] - cam.T_world_cam[:3, 3]) / np.linalg.norm(T[:3, 3] - cam.T_world_cam[:3, 3])
    hidden, _ = cam.render(np.array([T[:3, 3] + (T[:3, 3] - behind)]), objects=objects, noise=False)
    assert ClassicalDetector()(hidden[..., ::-1].copy()) == []  # a ball behind the blade is not seen
