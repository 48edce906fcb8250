"""The session's pictures: trajectories from above and the side with predicted against actual hit
points, the hitting plane, the landings with the target circles, the contact offsets on the paddle
face, one shot's prediction converging frame by frame, and a short spectator's GIF of one shot."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.runtime.runs import atomic_save_figure, atomic_write_bytes

OUTCOME_COLOURS = {"success": "tab:green", "outside_circle": "tab:olive", "wrong_quadrant": "tab:orange",
                   "own_half": "tab:purple", "net": "tab:brown", "off_table": "tab:red",
                   "missed_paddle": "tab:cyan", "unreachable_or_late": "black", "serve_fault": "tab:pink"}
INCOMING = "0.6"  # the incoming flight of a shot the paddle met (grey: no outcome colour is grey)
TARGET_COLOURS = {"A": "tab:blue", "B": "tab:orange", "C": "tab:green", "D": "tab:red"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(w: float = 7.0, h: float = 5.0):
    plt = _pyplot()
    return plt, plt.subplots(figsize=(w, h))


def _table(ax, top: bool) -> None:
    from matplotlib.patches import Rectangle

    if top:
        ax.add_patch(Rectangle((-C.HALF_WIDTH, -C.HALF_LENGTH), 2 * C.HALF_WIDTH, 2 * C.HALF_LENGTH, fc="#d8e6f3",
                               ec="k", lw=1))
        ax.plot([-C.NET_HALF_LENGTH, C.NET_HALF_LENGTH], [0, 0], "k-", lw=2)
        ax.axhline(C.HITTING_PLANE_Y, color="tab:red", ls=":", lw=1)
    else:
        ax.plot([-C.HALF_LENGTH, C.HALF_LENGTH], [0, 0], "k-", lw=3)
        ax.plot([0, 0], [0, C.NET_HEIGHT], "k-", lw=2)
        ax.axvline(C.HITTING_PLANE_Y, color="tab:red", ls=":", lw=1)


def _paths(shot):
    w = shot.run.world
    t, p, _ = w.truth_arrays()
    tc = w.contact.t if w.contact is not None else np.inf
    end = w.t_end if w.t_end is not None else t[-1] if len(t) else 0
    keep = t <= end
    return p[keep & (t <= tc)], p[keep & (t >= tc)]


def plot_session(run_dir: Path, shots) -> list[str]:
    """Write every picture into run_dir; returns their file names."""
    written = [_views(run_dir, shots), _hitting_plane(run_dir, shots), _landings(run_dir, shots),
               _offsets(run_dir, shots)]
    conv = _convergence(run_dir, shots)
    if conv:
        written.append(conv)
    return written


def _views(run_dir: Path, shots) -> str:
    plt = _pyplot()
    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1, 1.6]})
    _table(top, True)
    _table(side, False)
    z_top = 0.5
    for s in shots:
        inc, ret = _paths(s)
        col = OUTCOME_COLOURS[s.outcome.outcome]
        # a shot the paddle never met (a miss, a serve fault, a skip) is drawn whole in its outcome's colour
        inc_col = INCOMING if s.run.world.contact is not None else col
        for ax, (a, b) in ((top, (0, 1)), (side, (1, 2))):
            if len(inc):
                ax.plot(inc[:, a], inc[:, b], color=inc_col, lw=0.6)
            if len(ret):
                ax.plot(ret[:, a], ret[:, b], color=col, lw=0.9)
        for part in (inc, ret):
            if len(part):
                z_top = max(z_top, float(part[:, 2].max()))
        if s.run.aim is not None:
            top.plot(s.run.aim[0], s.run.aim[1], "x", color="tab:blue", ms=5)
            side.plot(s.run.aim[1], s.run.aim[2], "x", color="tab:blue", ms=5)
        c = s.run.world.contact
        if c is not None:
            top.plot(c.p_ball[0], c.p_ball[1], "o", mfc="none", color="k", ms=5)
            side.plot(c.p_ball[1], c.p_ball[2], "o", mfc="none", color="k", ms=5)
    top.set(xlabel="x (m)", ylabel="y (m)", title="From above", aspect="equal", xlim=(-1.0, 1.0), ylim=(-2.2, 1.8))
    side.set(xlabel="y (m)", ylabel="z (m)", title="From the side", xlim=(-2.2, 1.8), ylim=(-0.1, z_top + 0.1))
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=INCOMING, label="incoming (truth), of a shot that was hit"),
               Line2D([], [], ls="", marker="x", color="tab:blue", label="predicted hit point (System 1 aim)"),
               Line2D([], [], ls="", marker="o", mfc="none", color="k", label="actual contact")]
    handles += [Line2D([], [], color=c, label=o.replace("_", " ")) for o, c in OUTCOME_COLOURS.items()
                if any(s.outcome.outcome == o for s in shots)]
    side.legend(handles=handles, fontsize=7, loc="upper right")
    fig.tight_layout()
    atomic_save_figure(fig, run_dir / "trajectories.png")
    plt.close(fig)
    return "trajectories.png"


def _hitting_plane(run_dir: Path, shots) -> str:
    plt, (fig, ax) = _figure(6, 4.5)
    for s in shots:
        if s.run.aim is None or s.run.crossing is None:
            continue
        a, t = s.run.aim, s.run.crossing[1]
        ax.plot([t[0], a[0]], [t[2], a[2]], "-", color="0.7", lw=0.8)
        ax.plot(t[0], t[2], "o", color="k", ms=4)
        ax.plot(a[0], a[2], "x", color="tab:blue", ms=5)
    ax.set(xlabel="x (m)", ylabel="z (m)", aspect="equal",
           title=f"Hitting plane y = {C.HITTING_PLANE_Y:.2f} m: true crossing (o) and the committed aim (x)")
    ax.title.set_fontsize(9)
    atomic_save_figure(fig, run_dir / "hitting_plane.png")
    plt.close(fig)
    return "hitting_plane.png"


def plot_landings(run_dir: Path, shots, title: str | None = None) -> str:
    """landings.png: where the returns first landed against the four targets."""
    return _landings(run_dir, shots, title)


def _landings(run_dir: Path, shots, title: str | None = None) -> str:
    plt, (fig, ax) = _figure(6, 6)
    from matplotlib.patches import Circle, Rectangle

    ax.add_patch(Rectangle((-C.HALF_WIDTH, 0), 2 * C.HALF_WIDTH, C.HALF_LENGTH, fc="#d8e6f3", ec="k"))
    ax.plot([0, 0], [0, C.HALF_LENGTH], "w-", lw=1)
    ax.plot([-C.HALF_WIDTH, C.HALF_WIDTH], [C.HALF_LENGTH / 2] * 2, "k:", lw=0.8)
    for name, (tx, ty) in C.TARGETS.items():
        for r in C.SUCCESS_RADII:
            ax.add_patch(Circle((tx, ty), r, fill=False, color=TARGET_COLOURS[name], lw=0.8, ls="--"))
        ax.text(tx, ty, name, ha="center", va="center", fontsize=12, color=TARGET_COLOURS[name], weight="bold")
    for s in shots:
        xy = s.outcome.landing_xy
        if xy is not None and xy[1] > 0:
            ax.plot(xy[0], xy[1], "o", color=TARGET_COLOURS[s.outcome.target], ms=5, mec="k", mew=0.4)
    ax.set(xlim=(-0.9, 0.9), ylim=(-0.1, 1.5), aspect="equal", xlabel="x (m)", ylabel="y (m)",
           title=(title + "\n" if title else "") + "First landings of the returns, coloured by the region aimed at"
                 "\n(circles: 10, 20, 30 cm)")
    atomic_save_figure(fig, run_dir / "landings.png")
    plt.close(fig)
    return "landings.png"


def _offsets(run_dir: Path, shots) -> str:
    plt, (fig, ax) = _figure(5.5, 5.5)
    from matplotlib.patches import Circle

    R = 1000 * C.PADDLE_RADIUS
    ax.add_patch(Circle((0, 0), R, fc="#a51e1e", alpha=0.25, ec="#a51e1e"))
    ax.plot([0, 0], [-R - 60, -R], color="#7a4a20", lw=8)  # the handle, below the blade
    hits = 0
    for s in shots:
        c = s.run.world.contact
        if c is None:
            continue
        hits += 1
        ax.plot(c.offset_mm[0], c.offset_mm[1], "o", color="k", ms=4)
        if s.spike and s.spike.get("ok"):
            m = s.spike["measured_mm"]
            ax.plot(m[0], m[1], "+", color="tab:cyan", ms=8)
    ax.set(xlim=(-R - 20, R + 20), ylim=(-R - 70, R + 20), aspect="equal", xlabel="lateral (mm)",
           ylabel="vertical (mm)",
           title="Contact offsets on the paddle face\n(o truth, + measured by the spike camera)")
    if not hits:
        ax.text(0, 0, f"no contacts in these {len(shots)} shots", ha="center", va="center", fontsize=11)
    atomic_save_figure(fig, run_dir / "contact_offsets.png")
    plt.close(fig)
    return "contact_offsets.png"


def _convergence(run_dir: Path, shots) -> str | None:
    shot = next((s for s in shots if s.run.crossing is not None and
                 sum(f.prediction is not None and f.prediction.hittable for f in s.run.frames) >= 5), None)
    if shot is None:
        return None
    t_true, p_true = shot.run.crossing
    rows = [(f.t_arrival - t_true, 1000 * (f.prediction.point - p_true), 1000 * (f.prediction.time - t_true))
            for f in shot.run.frames if f.prediction is not None and f.prediction.hittable]
    lead = np.array([r[0] for r in rows])
    e = np.array([r[1] for r in rows])
    et = np.array([r[2] for r in rows])
    plt, (fig, ax) = _figure(7, 4.5)
    ax.plot(1000 * lead, e[:, 0], ".-", label="x error (mm)")
    ax.plot(1000 * lead, e[:, 2], ".-", label="z error (mm)")
    ax.plot(1000 * lead, et, ".-", label="time error (ms)")
    ax.axhline(0, color="k", lw=0.6)
    w = shot.run.world
    tb = w.events.t[(w.events.kind == 1) & (w.events.t < t_true)]
    for t in tb:
        ax.axvline(1000 * (t - t_true), color="tab:purple", ls=":", lw=1, label="bounce")
    ax.set(xlabel="frame arrival time relative to the true crossing (ms)", ylabel="prediction error",
           title=f"Shot {shot.index}: the hit prediction converging as frames arrive")
    ax.legend(fontsize=8)
    atomic_save_figure(fig, run_dir / "convergence.png")
    plt.close(fig)
    return "convergence.png"


def shot_gif(run_dir: Path, shot, fps: int = 30, name: str = "shot.gif") -> str:
    """A spectator's view of one shot from beside the table (rendered, 400 x 300) as an animated GIF,
    titled with the shot, its target and its outcome."""
    from PIL import Image, ImageDraw

    from spikepingpong.sim.camera import CameraConfig, RgbdCamera

    w = shot.run.world
    cam = RgbdCamera(CameraConfig(width=400, height=300, f_px=300.0, position=(2.9, -0.7, 1.0),
                                  look_at=(0.0, -0.55, 0.2), drop_probability=0.0))
    static = cam.render_static()
    ct = np.asarray(shot.run.cycles.t)
    cq = np.asarray(shot.run.cycles.q)
    t_end = w.t_end if w.t_end is not None else w.t
    title = (f"shot {shot.index} ({shot.label}): target {shot.run.target}, "
             f"{shot.outcome.outcome.replace('_', ' ')}")
    images = []
    for t in np.arange(w.t_launch - 0.05, t_end, 1.0 / fps):
        q = cq[min(len(cq) - 1, int(np.searchsorted(ct, t)))] if len(cq) else None
        objs = w.arm_objects(q) if q is not None else []
        p = w.ball_at(float(t))
        rgb, _ = cam.render(None if p is None else p[None], static=static, noise=False, objects=objs)
        img = Image.fromarray(rgb)
        ImageDraw.Draw(img).text((6, 4), title, fill=(0, 0, 0))  # Pillow's built-in bitmap font: no download
        images.append(img)
    if not images:
        raise ValueError("the shot has no frames to draw")
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    atomic_write_bytes(run_dir / name, buf.getvalue())
    return name
