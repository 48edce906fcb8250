"""A video worth watching: a few shots rendered by MuJoCo from the project's MJCF model (control/mjcf.py),
headless, 1280 x 720, as an MP4: the table, the net, the arm and its paddle following the joints it really
had, the ball with a short trail, the four target circles (the shot's own highlighted) and the return's
first bounce marked.

MuJoCo renders off-screen through EGL (MUJOCO_GL=egl, set here unless the environment names another
backend, e.g. osmesa; MuJoCo's own default, GLFW, needs a display). Where no GL
context can be made (no libEGL, no GPU driver, no Mesa), `shot_video` raises VideoUnavailable with the
reason, and the demo writes its GIF instead and says so. The MP4 is MPEG-4 Part 2 ('mp4v'), the codec
OpenCV's own wheels can write; every common player and FFmpeg-based reader decodes it.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from spikepingpong import constants as C

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: it picks its GL backend then

TRAIL = 8  # ball positions behind the current one
TRAIL_DT = 1 / 120  # s between them
TARGET_RGBA = {"A": (0.95, 0.3, 0.3), "B": (0.3, 0.85, 0.35), "C": (0.35, 0.55, 1.0), "D": (0.95, 0.85, 0.25)}


class VideoUnavailable(RuntimeError):
    """No off-screen GL context could be made, or no MP4 could be written."""


def _scene_xml(mount, width: int, height: int) -> str:
    from spikepingpong.control.mjcf import arm_mjcf

    xml = arm_mjcf(mount, scene=True)
    extra = ['<light pos="1.5 -2.5 3" dir="-0.4 0.6 -1" diffuse="0.5 0.5 0.5"/>']
    for name, (x, y) in C.TARGETS.items():
        r, g, b = TARGET_RGBA[name]
        extra.append(f'<geom name="target_{name}" type="cylinder" pos="{x} {y} 0.0008" size="{C.SUCCESS_RADII[0]} '
                     f'0.0008" rgba="{r} {g} {b} 0.25" contype="0" conaffinity="0"/>')
    extra.append('<body name="ball" mocap="true" pos="0 0 -5"><geom type="sphere" size="0.02" '
                 'rgba="1 0.55 0.05 1" contype="0" conaffinity="0"/></body>')
    for i in range(TRAIL):
        a = 0.55 * (1 - i / TRAIL)
        extra.append(f'<body name="trail{i}" mocap="true" pos="0 0 -5"><geom type="sphere" '
                     f'size="{0.016 * (1 - 0.6 * i / TRAIL):.4f}" rgba="1 0.7 0.3 {a:.3f}" contype="0" '
                     'conaffinity="0"/></body>')
    extra.append('<body name="landing" mocap="true" pos="0 0 -5"><geom type="cylinder" size="0.035 0.0015" '
                 'rgba="0.9 0.05 0.05 1" contype="0" conaffinity="0"/></body>')
    xml = xml.replace("</worldbody>", "".join(extra) + "</worldbody>")
    visual = (f'<visual><global offwidth="{width}" offheight="{height}"/><quality shadowsize="1024"/>'
              '<headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/></visual>')
    return xml.replace("<worldbody>", visual + "<worldbody>", 1)


def _landing_time(shot) -> float | None:
    from spikepingpong.physics.events import EventKind

    w = shot.run.world
    if w.contact is None or shot.outcome.landing_xy is None:
        return None
    ev = w.events
    after = [i for i in range(len(ev.t)) if ev.t[i] > w.contact.t + 1e-9 and ev.kind[i] == EventKind.TABLE]
    return float(min(ev.t[i] for i in after)) if after else None


def _probe_gl() -> None:
    """Make an off-screen GL context in a fresh interpreter first: a missing library or a driver that crashes
    fails there, with its own message, instead of in this process (where MuJoCo's half-made renderer also
    prints its destructor's errors)."""
    import subprocess
    import sys

    code = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); r = mujoco.Renderer(m, 16, 16); "
            "r.render(); r.close(); print('ok')")
    backend = os.environ.get("MUJOCO_GL", "(unset)")
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise VideoUnavailable(f"no off-screen GL context (MUJOCO_GL={backend}): {exc}") from None
    if p.returncode != 0 or "ok" not in p.stdout:
        lines = [ln for ln in (p.stderr or "").strip().splitlines() if ln and not ln.startswith(" ")]
        why = next((ln for ln in lines if ("Error" in ln or "error" in ln) and "ignored" not in ln),
                   lines[-1] if lines else f"exit status {p.returncode}")
        raise VideoUnavailable(f"no off-screen GL context (MUJOCO_GL={backend}): {why.strip()}")


def shot_video(path: Path | str, shots: list, fps: int = 30, slowdown: float = 2.0,
               size: tuple[int, int] = (1280, 720)) -> dict:
    """Render `shots` (ShotResults: their world's truth and the arm's true joints) one after another into
    the MP4 at `path` (written atomically). Returns the frame count and the time the render took."""
    import cv2

    if not shots:
        raise ValueError("shot_video: no shots to render")
    width, height = size
    t_start = time.perf_counter()
    _probe_gl()
    import mujoco

    model = mujoco.MjModel.from_xml_string(_scene_xml(shots[0].run.world.config.mount, width, height))
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as exc:  # no EGL / OSMesa library, no device: the GL context is what failed
        backend = os.environ.get("MUJOCO_GL", "(unset)")
        raise VideoUnavailable(f"no off-screen GL context (MUJOCO_GL={backend}): {type(exc).__name__}: {exc}") \
            from None
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.0, -0.45, 0.1)
    cam.distance, cam.azimuth, cam.elevation = 2.9, 155.0, -20.0
    mocap = {name: model.body_mocapid[model.body(name).id] for name in
             ["ball", "landing", *[f"trail{i}" for i in range(TRAIL)]]}
    target_geoms = {n: model.geom(f"target_{n}").id for n in C.TARGETS}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".mp4", dir=path.parent)
    os.close(fd)
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        os.unlink(tmp)
        raise VideoUnavailable("OpenCV could not open an MP4 writer (mp4v)")
    frames = 0
    hidden = np.array([0.0, 0.0, -5.0])
    try:
        for shot in shots:
            w = shot.run.world
            ct, cq = np.asarray(shot.run.cycles.t), np.asarray(shot.run.cycles.q_true).reshape(-1, 6)
            t_land = _landing_time(shot)
            for n, gid in target_geoms.items():
                r, g, b = TARGET_RGBA[n]
                model.geom_rgba[gid] = (r, g, b, 0.6 if n == shot.run.target else 0.18)
            t_end = w.t_end if w.t_end is not None else w.t
            title = (f"shot {shot.index}: target {shot.run.target}, {shot.outcome.outcome.replace('_', ' ')}"
                     + ("" if shot.outcome.distance_m is None else f", {100 * shot.outcome.distance_m:.0f} cm"))
            for t in np.arange(w.t_launch - 0.05, t_end + 0.1, 1.0 / (fps * slowdown)):
                if len(cq):
                    j = min(len(cq) - 1, int(np.searchsorted(ct, t)))
                    data.qpos[:6] = cq[j]
                p = w.ball_at(float(t))
                data.mocap_pos[mocap["ball"]] = hidden if p is None else p
                for i in range(TRAIL):
                    q = w.ball_at(float(t - (i + 1) * TRAIL_DT))
                    data.mocap_pos[mocap[f"trail{i}"]] = hidden if q is None or p is None else q
                landed = t_land is not None and t >= t_land
                xy = shot.outcome.landing_xy
                data.mocap_pos[mocap["landing"]] = (xy[0], xy[1], 0.0016) if landed else hidden
                mujoco.mj_kinematics(model, data)
                renderer.update_scene(data, camera=cam)
                bgr = np.ascontiguousarray(renderer.render()[:, :, ::-1])
                cv2.putText(bgr, title, (24, 48), cv2.FONT_HERSHEY_SIMPLEX, 1.1, (255, 255, 255), 2, cv2.LINE_AA)
                cv2.putText(bgr, f"t = {t - w.t_launch:+.3f} s  (x{1 / slowdown:.2g} speed)", (24, height - 28),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.8, (230, 230, 230), 2, cv2.LINE_AA)
                writer.write(bgr)
                frames += 1
        writer.release()
        os.replace(tmp, path)
    except BaseException:
        writer.release()
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        renderer.close()
    return {"file": path.name, "frames": frames, "shots": [s.index for s in shots], "size": [width, height],
            "fps": fps, "slowdown": slowdown, "render_s": time.perf_counter() - t_start}


def pick_shots(shots: list, n: int = 3) -> list:
    """A few shots worth watching: returns first (a success before the rest), then other hits, then any."""
    valid = [s for s in shots if s.outcome.outcome != "serve_fault"] or list(shots)
    order = sorted(valid, key=lambda s: (s.outcome.outcome != "success", s.run.world.contact is None, s.index))
    return sorted(order[:n], key=lambda s: s.index)
