"""Cameras that are not the simulator: recorded frames played back through the perception path, and the
RealSense camera driven through a stand-in for the SDK's module (no device here)."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from spikepingpong.cameras.realsense import RealSenseCamera, RealSenseError, list_devices
from spikepingpong.cameras.replay import FrameFolderWriter, ReplayCamera, ReplayError, replay_perception
from spikepingpong.cli import main
from spikepingpong.control.strike import READY_Q
from spikepingpong.interfaces import Frame
from spikepingpong.runtime.controller import Controller, ControllerConfig
from spikepingpong.runtime.session import SessionConfig, SessionRunner


@pytest.fixture(scope="module")
def recorded_shot():
    """One rendered shot, with every frame the controller was handed."""
    from spikepingpong.sim import world as W

    runner = SessionRunner(SessionConfig(shots=1, seed=21, spike=False, measure_spikes=False))
    seen: list = []
    read = W.SimCamera.read

    def tap(self, now):
        got = read(self, now)
        seen.extend(got)
        return got

    W.SimCamera.read = tap
    try:
        shot = runner.run_shot(0)
    finally:
        W.SimCamera.read = read
    return runner, shot, seen


@pytest.mark.slow
def test_a_frames_folder_replays_the_perception_path_of_the_run(tmp_path, recorded_shot):
    runner, shot, frames = recorded_shot
    with FrameFolderWriter(tmp_path / "f", runner.intr.K, runner.intr.width, runner.intr.height,
                           T_world_cam=runner.T_world_cam, source="sim") as w:
        for f in frames:
            w.add(f)
    cam = ReplayCamera.from_folder(tmp_path / "f")
    assert len(cam) == len(frames) == len(shot.run.frames)
    records = replay_perception(cam)
    for a, b in zip(records, shot.run.frames, strict=True):
        assert (a.detection is None) == (b.detection is None)
        if a.detection is not None:  # lossless colour: the detector sees the same pixels
            assert (a.detection.u, a.detection.v) == pytest.approx((b.detection.u, b.detection.v), abs=1e-9)
        if b.p_meas is not None and a.p_meas is not None:  # depth kept to 0.1 mm
            np.testing.assert_allclose(a.p_meas, b.p_meas, atol=5e-4)
    pa = [r.prediction for r in records if r.prediction is not None and r.prediction.hittable]
    pb = [r.prediction for r in shot.run.frames if r.prediction is not None and r.prediction.hittable]
    assert len(pa) == len(pb) > 3
    np.testing.assert_allclose(pa[-1].point, pb[-1].point, atol=3e-3)
    # the camera protocol: frames handed over once, by arrival, on a clock shifted to start at 10 s
    cam2 = ReplayCamera.from_folder(tmp_path / "f", start=10.0)
    first = cam2.read(10.0 + (frames[0].t_arrival - frames[0].t_exposure))
    assert len(first) == 1 and first[0].t_exposure == pytest.approx(10.0)
    assert cam2.read(10.0) == [] and not cam2.done


@pytest.mark.slow
def test_a_dataset_episode_replays_its_measurements(tmp_path, recorded_shot):
    from spikepingpong.data.dataset import EpisodeDataset
    from spikepingpong.runtime.session import make_recorder

    _, shot, _ = recorded_shot
    make_recorder(tmp_path / "ds", "launcher-center-v0", 21)(shot)
    cam = ReplayCamera.from_dataset(tmp_path / "ds", 0)
    records = replay_perception(cam)
    m = EpisodeDataset(tmp_path / "ds").measurements(0)
    pf = np.asarray(m.column("p_filtered").combine_chunks().flatten()).reshape(-1, 3)
    got = np.array([r.p_filt if r.p_filt is not None else np.full(3, np.nan) for r in records])
    np.testing.assert_allclose(got, pf, atol=1e-6, equal_nan=True)  # the filter's states, again
    assert main(["cameras", "replay", str(tmp_path / "ds"), "--json"]) == 0
    with pytest.raises(IndexError):
        ReplayCamera.from_dataset(tmp_path / "ds", 5)


def test_bad_recordings_are_clear_errors(tmp_path):
    K = np.array([[300.0, 0, 32], [0, 300.0, 24], [0, 0, 1]])
    w = FrameFolderWriter(tmp_path / "f", K, 64, 48)
    w.add(Frame(np.zeros((48, 64, 3), np.uint8), np.ones((48, 64), np.float32), 0.0, 0.03))
    with pytest.raises(ReplayError, match="colour"):
        w.add(Frame(np.zeros((10, 10, 3), np.uint8), np.ones((48, 64), np.float32), 0.1, 0.13))
    with pytest.raises(ReplayError, match="non-finite"):
        w.add(Frame(np.zeros((48, 64, 3), np.uint8), np.ones((48, 64), np.float32), np.nan, 0.13))
    with pytest.raises(ReplayError, match="cut short"):  # not closed: no frames.csv
        ReplayCamera.from_folder(tmp_path / "f")
    w.close()
    cam = ReplayCamera.from_folder(tmp_path / "f")
    f = cam.read(1.0)[0]
    assert f.bgr.shape == (48, 64, 3) and float(np.nanmean(f.depth)) == pytest.approx(1.0, abs=1e-4)
    with pytest.raises(ReplayError, match="not empty"):
        FrameFolderWriter(tmp_path / "f", K, 64, 48)
    meta = json.loads((tmp_path / "f" / "camera.json").read_text())
    (tmp_path / "f" / "camera.json").write_text(json.dumps(dict(meta, version=99)))
    with pytest.raises(ReplayError, match="version"):
        ReplayCamera.from_folder(tmp_path / "f")
    with pytest.raises(ReplayError, match="pose"):
        replay_perception(ReplayCamera(cam.frames, K, 64, 48))
    from spikepingpong.cameras.replay import RecordedFrame

    with pytest.raises(ReplayError, match="order of arrival"):
        ReplayCamera([RecordedFrame(0.0, 0.05), RecordedFrame(0.02, 0.04)], K, 64, 48)
    assert main(["cameras", "replay", str(tmp_path)]) == 2


class FakeRs(types.SimpleNamespace):
    """The subset of pyrealsense2 the camera uses, serving given frames (bgr, depth m, ms, domain)."""


def _fake_sdk(frames, domain="global_time", serials=("123",), sensor_minus_frame_us=None, scale=0.001):
    rs = FakeRs()
    rs.__version__ = "2.0-fake"
    rs.stream = types.SimpleNamespace(color="color", depth="depth")
    rs.format = types.SimpleNamespace(bgr8="bgr8", z16="z16")
    rs.camera_info = types.SimpleNamespace(name="name", serial_number="serial", firmware_version="fw",
                                           usb_type_descriptor="usb")
    rs.timestamp_domain = types.SimpleNamespace(hardware_clock="hw", system_time="sys", global_time="global")
    rs.frame_metadata_value = types.SimpleNamespace(sensor_timestamp="sensor", frame_timestamp="frame")
    rs.option = types.SimpleNamespace(global_time_enabled="global_time_enabled")

    class Sensor:
        options: dict = {}

        def supports(self, o):
            return True

        def set_option(self, o, v):
            self.options[o] = v

    sensor = Sensor()
    rs.sensor = sensor

    class Dev:
        def __init__(self, serial):
            self.serial = serial

        def supports(self, k):
            return True

        def get_info(self, k):
            return {"name": "Intel RealSense D455", "serial": self.serial, "fw": "5.16", "usb": "3.2"}[k]

        def first_depth_sensor(self):
            return types.SimpleNamespace(get_depth_scale=lambda: scale)

        def query_sensors(self):
            return [sensor]

    rs.context = lambda: types.SimpleNamespace(query_devices=lambda: [Dev(s) for s in serials])

    class Config:
        def __init__(self):
            self.streams, self.device = [], None

        def enable_device(self, s):
            self.device = s

        def enable_stream(self, *a):
            self.streams.append(a)

    rs.config = Config
    intr = types.SimpleNamespace(fx=390.5, fy=390.1, ppx=321.2, ppy=239.4, coeffs=[0.01, -0.02, 0.0, 0.0, 0.003])

    class VFrame:
        def __init__(self, data, ms=None, number=None):
            self.data, self.ms, self.number = data, ms, number

        def get_frame_number(self):
            return self.number

        def __bool__(self):
            return True

        def get_data(self):
            return self.data

        def get_timestamp(self):
            return self.ms

        def get_frame_timestamp_domain(self):
            return getattr(rs.timestamp_domain, {"global_time": "global_time", "hardware_clock": "hardware_clock",
                                                 "system_time": "system_time"}[domain])

        def supports_frame_metadata(self, k):
            return sensor_minus_frame_us is not None

        def get_frame_metadata(self, k):
            return 1_000_000 + (sensor_minus_frame_us if k == "sensor" else 0)

    queue = list(frames)
    counter = list(range(len(frames)))

    class Pipeline:
        def start(self, config):
            self.config = config
            prof = types.SimpleNamespace(as_video_stream_profile=lambda: types.SimpleNamespace(
                get_intrinsics=lambda: intr))
            return types.SimpleNamespace(get_device=lambda: Dev(serials[0]), get_stream=lambda s: prof)

        def poll_for_frames(self):
            if not queue:
                return None
            bgr, depth_m, ms, *number = queue.pop(0)
            units = np.where(np.isfinite(depth_m), np.round(depth_m / scale), 0).astype(np.uint16)
            n = number[0] if number else counter.pop(0)
            return types.SimpleNamespace(color=VFrame(bgr, ms, n), depth=VFrame(units))

        def stop(self):
            pass

    rs.pipeline = Pipeline

    class Align:
        def __init__(self, to):
            assert to == "color"

        def process(self, fs):
            return types.SimpleNamespace(get_color_frame=lambda: fs.color, get_depth_frame=lambda: fs.depth)

    rs.align = Align
    return rs


def test_realsense_frames_reach_the_controller_on_its_clock(recorded_shot):
    runner, shot, frames = recorded_shot
    clock = [100.0]
    wall_minus_clock = 1.7e9
    ms = [1000 * (f.t_exposure + wall_minus_clock) for f in frames[:30]]
    rs = _fake_sdk([(f.bgr, f.depth, t) for f, t in zip(frames[:30], ms, strict=True)])
    import time as _time

    real_time = _time.time
    try:
        _time.time = lambda: clock[0] + wall_minus_clock
        cam = RealSenseCamera(clock=lambda: clock[0], rs=rs, max_frames_per_read=100)
        assert cam.K[0, 0] == 390.5 and cam.K[1, 2] == 239.4 and cam.dist[4] == 0.003
        got = cam.read(clock[0])
    finally:
        _time.time = real_time
    assert len(got) == 30
    np.testing.assert_allclose([g.t_exposure for g in got], [f.t_exposure for f in frames[:30]], atol=1e-6)
    assert got[0].bgr.dtype == np.uint8 and got[0].bgr.shape == (480, 640, 3)
    valid = np.isfinite(frames[0].depth) & (frames[0].depth < 60)
    np.testing.assert_allclose(got[0].depth[valid], frames[0].depth[valid], atol=6e-4)  # 1 mm units
    # the controller runs unchanged on them: the same detections as in the simulated run
    ctrl = Controller(runner.intr, runner.T_world_cam, ControllerConfig())
    ctrl.reset(READY_Q, "A")
    recs = [ctrl.on_frame(g, g.t_exposure + 0.03) for g in got]
    for a, b in zip(recs, shot.run.frames[:30], strict=True):
        assert (a.detection is None) == (b.detection is None)


def test_realsense_time_domains_and_devices():
    img, depth = np.zeros((480, 640, 3), np.uint8), np.full((480, 640), 2.0)
    # the camera's own clock: offset by the smallest arrival minus timestamp so far
    rs = _fake_sdk([(img, depth, 5000.0, 7), (img, depth, 5016.7, 8), (img, depth, 5033.4, 11)],
                   domain="hardware_clock", sensor_minus_frame_us=-1000)
    clock = iter([1.0, 1.015, 1.2])  # arrivals: the second came sooner after its stamp, the third late
    cam = RealSenseCamera(clock=lambda: next(clock), rs=rs, hardware_latency_s=0.012)
    assert rs.sensor.options == {"global_time_enabled": 1}  # host-synchronised times asked for first
    got = cam.read(0.0)
    # each stamp moved 1 ms earlier (mid-exposure), then by the smallest arrival-minus-stamp seen so far,
    # less the device's shortest exposure-to-arrival delay
    t = [4.999, 5.0157, 5.0324]
    off1, off2 = 1.0 - t[0], 1.015 - t[1]
    assert [g.t_exposure for g in got] == pytest.approx([t[0] + off1 - 0.012, t[1] + off2 - 0.012,
                                                         t[2] + off2 - 0.012], abs=1e-9)
    assert [g.t_arrival for g in got] == [1.0, 1.015, 1.2]
    assert cam.dropped == 2  # frames 9 and 10 never arrived
    assert list_devices(_fake_sdk([], serials=("a", "b")))[1]["serial"] == "b"
    with pytest.raises(RealSenseError, match="serial 9"):
        RealSenseCamera(serial="9", rs=_fake_sdk([]))
    with pytest.raises(RealSenseError, match="no RealSense camera is connected"):
        RealSenseCamera(rs=_fake_sdk([], serials=()))


def test_the_cameras_command(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails: the SDK is missing
    assert main(["cameras"]) == 2
    assert "pip install 'spikepingpong[hardware]'" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "pyrealsense2", _fake_sdk([], serials=("77",)))
    assert main(["cameras", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sdk"] and out["devices"][0]["serial"] == "77"
    monkeypatch.setitem(sys.modules, "pyrealsense2", _fake_sdk([], serials=()))
    assert main(["cameras"]) == 0
    assert "no RealSense camera is connected" in capsys.readouterr().out
