"""The demo's MP4 (MuJoCo, headless) and its fallback to the GIF where no GL context can be made."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spikepingpong.runtime.session import SessionConfig, run_session
from spikepingpong.runtime.video import VideoUnavailable, pick_shots, shot_video

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def shots():
    return run_session(SessionConfig(shots=3, seed=3, spike=False, measure_spikes=False, camera="model")).shots


def test_the_video_shows_the_shots(tmp_path, shots):
    import cv2

    picked = pick_shots(shots, n=2)
    assert len(picked) == 2 and [s.index for s in picked] == sorted(s.index for s in picked)
    try:
        info = shot_video(tmp_path / "v.mp4", picked, fps=20, slowdown=1.0, size=(320, 180))
    except VideoUnavailable as exc:  # a machine without EGL or OSMesa: the demo's fallback is tested below
        pytest.skip(f"no off-screen GL here: {exc}")
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    expected = sum(len(np.arange(s.run.world.t_launch - 0.05, s.run.world.t_end + 0.1, 1 / 20)) for s in picked)
    assert len(frames) == info["frames"] == expected
    assert frames[0].shape == (180, 320, 3)
    # the scene is drawn and moves: the arm swings and the ball flies
    assert frames[len(frames) // 4].mean() > 20
    assert np.abs(frames[5].astype(int) - frames[len(frames) // 4].astype(int)).mean() > 0.5
    assert not list(tmp_path.glob(".v.*"))  # written to a temporary name and renamed


@pytest.mark.parametrize("where", ["probe", "renderer", "mid-render"])
def test_no_gl_context_falls_back_to_the_gif(tmp_path, monkeypatch, capsys, where):
    import mujoco

    from spikepingpong.runtime import video
    from spikepingpong.runtime.demo import run_demo

    def no_gl(*a, **k):
        raise RuntimeError("no EGL display")

    def no_probe():
        raise VideoUnavailable("no off-screen GL context (MUJOCO_GL=egl): libEGL.so.1 not found")

    if where == "probe":  # the fresh interpreter could not make a context
        monkeypatch.setattr(video, "_probe_gl", no_probe)
    else:
        monkeypatch.setattr(video, "_probe_gl", lambda: None)
        if where == "renderer":
            monkeypatch.setattr(mujoco, "Renderer", no_gl)
        else:
            monkeypatch.setattr(video, "_landing_time", no_gl)  # fails after the renderer exists
    res = run_demo(shots=1, seed=2, out=tmp_path, spike=False, progress=False, camera="model")
    assert (res.run_dir / "shot.gif").stat().st_size > 5_000 and not (res.run_dir / "shots.mp4").exists()
    assert not list(res.run_dir.glob(".shots*"))  # no half-written video left
    summary = json.loads((res.run_dir / "summary.json").read_text())
    why = summary["video"].get("unavailable") or summary["video"].get("failed")
    assert ("libEGL" if where == "probe" else "no EGL display") in why
    assert "writing the GIF instead" in capsys.readouterr().err
