"""The camera model (sim/camera_model.py): its error model round-trips and refuses bad files, its frames
keep the rendered camera's contract, the controller uses its measurements, and the fit counts right."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.interfaces import BallMeasurement, Frame
from spikepingpong.runtime.camera_fit import _miss_rates, fit
from spikepingpong.sim.camera import CameraConfig, Capsule, Disc, RgbdCamera, _ray_capsule
from spikepingpong.sim.camera_model import (
    BLUR_EDGES_PX,
    OCCLUSION_EDGES,
    SHIPPED,
    CameraErrorModel,
    CameraModelError,
    ModelCamera,
    camera_signature,
    occlusion,
)


def _model(miss: float = 0.0, residual=(0.5, -0.25, 0.1, 0.002)) -> CameraErrorModel:
    nb, no = len(BLUR_EDGES_PX) - 1, len(OCCLUSION_EDGES) - 1
    return CameraErrorModel({(0, 3): np.tile(residual, (30, 1))}, np.full((nb, no), miss),
                            camera_signature(CameraConfig()), {"seed": 1})


def _still(p):
    return lambda t: np.asarray(p, float)


def test_the_model_adds_its_residual_to_the_true_projection():
    cam = ModelCamera(_model(), rng=np.random.default_rng(0))
    p = np.array([0.1, -0.5, 0.3])
    u, v, z = cam.project(p)
    b = cam.measure(0.5, _still(p))
    assert b.found and (b.u, b.v) == pytest.approx((u + 0.5, v - 0.25))
    assert b.z_centre == pytest.approx(z + 0.002) and b.radius == pytest.approx(385.0 * C.BALL_RADIUS / z + 0.1)
    # no ball, or a ball behind the camera or outside the image: nothing is found
    assert not cam.measure(0.5, lambda t: None).found
    assert not cam.measure(0.5, _still([0.0, -0.5, 40.0])).found


def test_frames_keep_the_cameras_timing_and_drop_rate():
    cfg = CameraConfig(drop_probability=0.2)
    cam = ModelCamera(_model(), cfg, rng=np.random.default_rng(3))
    frames = [cam.capture(k / 60, _still([0.0, -0.5, 0.3])) for k in range(2000)]
    kept = [f for f in frames if f is not None]
    assert abs(1 - len(kept) / 2000 - 0.2) < 0.03
    f = kept[0]
    assert isinstance(f, Frame) and f.t_arrival - f.t_exposure == pytest.approx(cfg.latency_s) and f.ball.found


def test_a_decision_frame_is_rendered_on_demand_as_the_rendered_camera_draws_it():
    p = np.array([0.05, -0.9, 0.25])
    cam = ModelCamera(_model(), rng=np.random.default_rng(5))
    frame = cam.capture(0.5, _still(p))
    assert frame.bgr.size == 0 and frame.render is not None  # nothing drawn until asked
    img = frame.colour()
    truth = RgbdCamera(rng=np.random.default_rng(9)).capture(0.5, _still(p)).bgr
    assert img.shape == truth.shape and img.dtype == np.uint8
    diff = img.astype(float) - truth
    assert abs(diff.mean()) < 0.3 and np.abs(diff).mean() < 5.0  # the same scene: only the sensor noise differs
    u, v, _ = cam.project(p)
    assert np.abs(img[int(v), int(u)].astype(float) - truth[int(v), int(u)]).max() < 40  # the ball where it is
    # drawn from a stream of its own: the same seeds draw the same image, and asking changes no measurement
    again = ModelCamera(_model(), rng=np.random.default_rng(5)).capture(0.5, _still(p))
    assert np.array_equal(again.colour(), img) and again.ball == frame.ball
    later = [cam.capture(0.5 + k / 60, _still(p)).ball for k in range(1, 4)]
    never = ModelCamera(_model(), rng=np.random.default_rng(5))
    never.capture(0.5, _still(p))  # the same frame, its image never asked for
    assert [never.capture(0.5 + k / 60, _still(p)).ball for k in range(1, 4)] == later
    # a frame with its own image keeps it
    own = Frame(truth, np.zeros(truth.shape[:2], np.float32), 0.5, 0.53, render=lambda: img)
    assert own.colour() is truth


def test_a_hidden_ball_is_missed_at_the_fitted_rate():
    cam_r = RgbdCamera()
    p = np.array([0.0, -0.9, 0.25])
    o = cam_r.T_world_cam[:3, 3]
    between = o + 0.5 * (p - o)  # a blade halfway, facing the camera, larger than the ball's cone there
    blade = Disc(between, (o - p) / np.linalg.norm(o - p), 0.05)
    assert occlusion(cam_r, p, [blade]) == pytest.approx(1.0)
    assert occlusion(cam_r, p, []) == 0.0
    nb, no = len(BLUR_EDGES_PX) - 1, len(OCCLUSION_EDGES) - 1
    rates = np.zeros((nb, no))
    rates[:, -1] = 0.75
    m = CameraErrorModel(_model().residuals, rates, camera_signature(CameraConfig()))
    cam = ModelCamera(m, rng=np.random.default_rng(5))
    found = [cam.measure(0.0, _still(p), [blade]).found for _ in range(2000)]
    assert abs(1 - np.mean(found) - 0.75) < 0.03
    assert all(cam.measure(0.0, _still(p)).found for _ in range(50))  # in plain view: never missed


def test_objects_far_from_the_line_of_sight_are_not_cast_and_the_share_is_the_same():
    """Occlusion prunes objects farther from the camera-to-ball segment than any ray to the ball comes; on
    random arm poses and balls in front of, beside and behind the links, the hidden share is the one every
    object's rays give, and some objects were pruned and some shares partial."""
    from spikepingpong.control.arm import SimulatedArm
    from spikepingpong.physics import DEFAULT, BallState
    from spikepingpong.sim.camera import _segment_gap
    from spikepingpong.sim.landing import LandingCamera
    from spikepingpong.sim.world import World, WorldConfig

    rng = np.random.default_rng(8)
    cam = RgbdCamera()
    arm = SimulatedArm()
    arm.connect()
    world = World(BallState(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))), DEFAULT, cam, LandingCamera(),
                  WorldConfig(), arm=arm)
    o = cam.T_world_cam[:3, 3]
    partial = pruned = 0
    for _ in range(150):
        q = rng.uniform(-1.2, 1.2, 6)
        objs = world.arm_objects(q)
        target = objs[rng.integers(len(objs))]  # a ball near one of them, either side of it
        c = target.centre if isinstance(target, Disc) else target.a + rng.random() * (target.b - target.a)
        p = o + (c - o) * rng.uniform(0.8, 1.2) + rng.normal(0, 0.05, 3)
        full = occlusion(cam, p, objs, prune=False)
        assert occlusion(cam, p, objs) == full
        partial += 0 < full < 1
        pruned += sum(_segment_gap(*(np.ascontiguousarray(x, float) for x in (
            (ob.centre, ob.centre) if isinstance(ob, Disc) else (ob.a, ob.b))), o, p) > ob.radius + 0.03 for ob in objs)
    assert partial >= 10 and pruned >= 300
    # the gap itself: crossing, parallel and point-to-segment cases against a dense sampling
    for _ in range(50):
        a, b, c, d = rng.normal(0, 1, (4, 3))
        if rng.random() < 0.2:
            d = c + 2.0 * (b - a)  # parallel
        if rng.random() < 0.2:
            b = a.copy()  # a point
        u = np.linspace(0, 1, 301)
        P, Q = a + u[:, None] * (b - a), c + u[:, None] * (d - c)
        dense = np.min(np.linalg.norm(P[:, None] - Q[None], axis=-1))
        assert _segment_gap(a, b, c, d) <= dense + 1e-12 and _segment_gap(a, b, c, d) > dense - 0.01


def test_model_files_round_trip_and_bad_ones_are_refused(tmp_path):
    m = _model()
    path = tmp_path / "m.json"
    path.write_text(json.dumps(m.to_json()))
    back = CameraErrorModel.load(path)
    assert np.allclose(back.residuals[(0, 3)], m.residuals[(0, 3)]) and np.array_equal(back.miss_rate, m.miss_rate)
    with pytest.raises(CameraModelError, match="no camera model"):
        CameraErrorModel.load(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("[1, 2")
    with pytest.raises(CameraModelError, match="not a camera model"):
        CameraErrorModel.load(tmp_path / "bad.json")
    d = m.to_json()
    d["miss_rate"][0][0] = 1.5
    (tmp_path / "rate.json").write_text(json.dumps(d))
    with pytest.raises(CameraModelError, match="malformed"):
        CameraErrorModel.load(tmp_path / "rate.json")
    with pytest.raises(CameraModelError, match="another camera"):
        ModelCamera(m, CameraConfig(f_px=500.0))


def test_the_shipped_model_loads_and_was_fitted_on_the_default_camera():
    m = CameraErrorModel.load(SHIPPED)
    assert m.camera == camera_signature(CameraConfig()) and m.provenance["frames"] > 1000
    pooled = np.concatenate(list(m.residuals.values()))
    assert np.median(np.abs(pooled[:, :2])) < 1.0  # px: the detector is sub-pixel on most frames


def test_fit_bins_residuals_and_counts_misses():
    rows = [{"blur": 0.2, "z": 2.1, "occlusion": 0.0, "found": True, "residual": (0.1, 0.2, 0.0, 0.001)}] * 40
    rows += [{"blur": 0.2, "z": 2.1, "occlusion": 1.0, "found": False}] * 15
    rows += [{"blur": 0.2, "z": 2.1, "occlusion": 1.0, "found": True, "residual": (3.0, 3.0, 1.0, 0.01)}] * 5
    m = fit(rows, CameraConfig(), {"seed": 9})
    assert set(m.residuals) == {(0, 2)} and len(m.residuals[(0, 2)]) == 45
    assert m.miss_rate[0, 0] == 0.0 and m.miss_rate[0, -1] == pytest.approx(0.75)
    assert m.miss_rate[5, -1] == pytest.approx(0.75)  # a blur with no frames takes the column's rate
    rates = _miss_rates(np.array([[100.0, 0, 0, 0, 20]]), np.array([[0.0, 0, 0, 0, 20]]))
    assert rates[0, 0] == 0 and rates[0, -1] == 1 and np.all(np.diff(rates[0]) > 0)  # empty columns: between


def test_the_controller_uses_a_cameras_own_measurement():
    from spikepingpong.control.strike import READY_Q
    from spikepingpong.perception.calibration import pixel_to_world
    from spikepingpong.runtime.controller import Controller, ControllerConfig
    from spikepingpong.sim.camera import calibrated_camera

    intr, T, _ = calibrated_camera(RgbdCamera())
    ctl = Controller(intr, T, ControllerConfig())
    ctl.reset(READY_Q, "A", np.random.default_rng(0))
    empty = (np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0), np.float32))
    rec = ctl.on_frame(Frame(*empty, 0.0, 0.03, BallMeasurement(True, 300.0, 200.0, 6.0, 2.5)), 0.03)
    assert rec.detection is not None and np.allclose(rec.p_meas, pixel_to_world(300.0, 200.0, 2.5, intr, T))
    for bad in (BallMeasurement(True, np.nan, 200.0, 6.0, 2.5), BallMeasurement(True, 300.0, 200.0, 6.0, -1.0),
                BallMeasurement(False)):
        rec = ctl.on_frame(Frame(*empty, 0.02, 0.05, bad), 0.05)
        assert rec.detection is None and rec.p_meas is None  # a non-finite or impossible report is a miss


@pytest.mark.slow
def test_a_session_on_the_camera_model_hits_the_ball():
    from spikepingpong.runtime.session import SessionConfig, run_session

    res = run_session(SessionConfig(shots=3, seed=44, spike=False, measure_spikes=False, camera="model"))
    s = res.summary
    assert s["hit_rate"] >= 0.5 and s["aim_error_mm"]["n"] >= 2
    frames = [f for x in res.shots for f in x.run.frames]
    assert sum(f.detection is not None for f in frames) > 40


def _ray_capsule_numpy(o, d, cap):
    """The capsule's ray distances written out in numpy (the version the compiled kernel replaced)."""
    a, b = np.asarray(cap.a, float), np.asarray(cap.b, float)
    ba, oa = b - a, o - a
    baba, baoa, oaoa = ba @ ba, ba @ oa, oa @ oa
    bard, rdoa = d @ ba, d @ oa
    r2 = cap.radius ** 2
    qa, qb, qc = baba - bard * bard, baba * rdoa - baoa * bard, baba * oaoa - baoa * baoa - r2 * baba
    h = qb * qb - qa * qc
    out = np.full(len(d), np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-qb - np.sqrt(np.where(h >= 0, h, 0.0))) / qa
        y = baoa + t * bard
        body = (h >= 0) & (y > 0) & (y < baba) & (t > 0)
        out[body] = t[body]
        for centre, side in ((a, y <= 0), (b, y >= baba)):
            oc = o - centre
            b2 = d @ oc
            h2 = b2 * b2 - (oc @ oc - r2)
            t2 = -b2 - np.sqrt(np.where(h2 >= 0, h2, 0.0))
            end = ~body & side & (h2 >= 0) & (t2 > 0)
            out[end] = np.minimum(out[end], t2[end])
    return out


def test_the_compiled_capsule_distance_is_the_geometry_and_the_numpy_version():
    o = np.zeros(3)
    cap = Capsule(np.array([-0.2, 0.0, 2.0]), np.array([0.2, 0.0, 2.0]), 0.05)
    rays = np.array([[0.0, 0.0, 1.0],  # the middle of the body: 2 - r
                     [0.0, 0.0, -1.0],  # away from it: missed
                     [0.23, 0.0, 2.0], [-0.23, 0.0, 2.0],  # beyond each end's centre: its sphere
                     [0.0, 0.2, 2.0]])  # wide of it: missed
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    got = _ray_capsule(o, rays, cap)
    assert got[0] == pytest.approx(1.95, abs=1e-12)
    assert np.isinf(got[1]) and np.isinf(got[4])
    centre_b = np.array([0.2, 0.0, 2.0])  # the ray at 0.23/2 passes the end sphere at b off its centre:
    tc = rays[2] @ centre_b  # the nearer root of |t d - c| = r
    assert got[2] == pytest.approx(tc - np.sqrt(tc * tc - (centre_b @ centre_b - 0.05 ** 2)), abs=1e-12)
    assert got[3] == pytest.approx(got[2], abs=1e-12)  # the mirror image at a
    rng = np.random.default_rng(7)
    for _ in range(200):  # random capsules and rays about them, from outside and from inside one
        a = rng.normal(0.0, 0.5, 3) + np.array([0.0, 0.0, 3.0])
        cap = Capsule(a, a + rng.normal(0.0, 0.3, 3), 0.02 + 0.1 * rng.random())
        o = rng.normal(0.0, 1.0, 3) if rng.random() < 0.9 else a.copy()
        d = 0.5 * (cap.a + cap.b) + rng.normal(0.0, 0.25, (500, 3)) - o
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        want, got = _ray_capsule_numpy(o, d, cap), _ray_capsule(o, d, cap)
        assert np.array_equal(np.isfinite(want), np.isfinite(got))
        hit = np.isfinite(want)
        # the same to rounding (numpy's dot products sum in another order)
        np.testing.assert_allclose(got[hit], want[hit], rtol=1e-10, atol=0)



def test_projection_rays_and_scene_follow_the_cameras_pose_when_it_is_replaced():
    from spikepingpong.geometry import look_at

    cam = RgbdCamera(CameraConfig())
    p = np.array([0.1, -1.2, 0.3])
    first = cam.project(p)  # the pose's inverse, the rays and the static scene are kept for the next frames
    _, depth_before = cam.expose(0.0, lambda t: None, rng=np.random.default_rng(0))
    cam.T_world_cam = look_at(np.array([0.5, -3.0, 1.5]), np.zeros(3))
    np.testing.assert_array_equal(cam.rays(1)[1], [0.5, -3.0, 1.5])  # cast anew from the new pose
    _, depth_after = cam.expose(0.0, lambda t: None, rng=np.random.default_rng(0))
    assert np.median(np.abs(depth_after - depth_before)) > 0.05  # the scene drawn again from there
    T = np.linalg.inv(cam.T_world_cam)
    pc = T[:3, :3] @ p + T[:3, 3]
    K = cam.config.K
    np.testing.assert_allclose(cam.project(p), [K[0, 0] * pc[0] / pc[2] + K[0, 2], K[1, 1] * pc[1] / pc[2] + K[1, 2],
                                                pc[2]], rtol=1e-12)
    assert not np.allclose(cam.project(p), first)
