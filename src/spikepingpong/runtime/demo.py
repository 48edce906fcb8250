"""The main job: a simulated session through the full pipeline, with its results table and pictures.

50 launcher shots by default: rendered 60 Hz RGB-D frames -> detector -> 3-D point -> filter ->
prediction -> stroke -> strike plan -> EGM commands every 4 ms to the arm -> racket contact -> the
return's landing; the spike camera records each contact and its offset is measured from the spikes.
Writes summary.json, the pictures and an MP4 of a few shots (MuJoCo; a GIF of one shot where no GL
context can be made) to a timestamped run folder (and, with
`record`, every episode as a dataset beside them).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path

from spikepingpong.atomic import json_safe
from spikepingpong.runtime.controller import ControllerConfig
from spikepingpong.runtime.parallel import ClusterSpec, open_executor
from spikepingpong.runtime.plots import plot_session, shot_gif
from spikepingpong.runtime.progress import shot_progress
from spikepingpong.runtime.runs import atomic_write_json, make_run_dir
from spikepingpong.runtime.session import SessionConfig, SessionResult, make_recorder, run_session


@dataclass
class DemoResult:
    run_dir: Path
    summary: dict
    files: list[str]
    session: SessionResult


def run_demo(shots: int = 50, seed: int = 0, out: Path | str = "runs", scenario: str = "launcher-center-v0",
             backend: str = "sim", predictor: str = "system1", spike: bool = True, record: bool = False,
             gif: bool = True, progress: bool = True, detector=None, system2: str = "none",
             policy: str = "fixed", cluster: ClusterSpec | None = None, camera: str = "rendered",
             video: bool = True) -> DemoResult:
    """The demo; `cluster` says where its shots run (None: in this process; see runtime/parallel.py).
    `video`: an MP4 of a few shots rendered by MuJoCo (runtime/video.py), which replaces the GIF; where no
    GL context can be made the GIF is written instead (if `gif`), and the summary says why."""
    config = SessionConfig(shots=shots, seed=seed, scenario=scenario, backend=backend, spike=spike,
                           measure_spikes=spike, controller=replace(ControllerConfig(), predictor=predictor),
                           system2=system2, stroke=policy, camera=camera)
    from spikepingpong.sim import make_scenario

    make_scenario(scenario)  # an unknown name fails here, before a run folder is made
    run_dir = make_run_dir(out, "demo")
    recorder = make_recorder(run_dir / "dataset", scenario, seed, predictor, system2, policy,
                             camera=camera) if record else None
    try:
        with shot_progress(f"{backend}: shots", shots, enabled=progress, transient=True) as tick, \
                open_executor(cluster) as ex:
            session = run_session(config, progress=lambda i, shot: tick(shot), recorder=recorder, detector=detector,
                                  executor=ex)
    except BaseException:  # Ctrl-C or a failure: no run folder that looks like a finished run
        _abandon(run_dir)
        raise
    summary = dict(session.summary)
    summary["job"] = "demo"
    summary["predictor"] = predictor
    summary["policy"] = policy
    files = plot_session(run_dir, session.shots)
    made_video = False
    if video:
        from spikepingpong.runtime.video import VideoUnavailable, pick_shots, shot_video

        try:
            info = shot_video(run_dir / "shots.mp4", pick_shots(session.shots))
            files.append(info["file"])
            summary["video"] = info
            made_video = True
        except VideoUnavailable as exc:
            summary["video"] = {"unavailable": str(exc)}
            print(f"no MP4 video ({exc}); " + ("writing the GIF instead" if gif else "and --no-gif: no GIF either"),
                  file=sys.stderr)
        except Exception as exc:  # a render that failed part-way: the session's results are kept all the same
            summary["video"] = {"failed": f"{type(exc).__name__}: {exc}"}
            print(f"the MP4 video failed ({type(exc).__name__}: {exc}); "
                  + ("writing the GIF instead" if gif else "and --no-gif: no GIF either"), file=sys.stderr)
    if gif and not made_video:
        hit = next((s for s in session.shots if s.run.world.contact is not None), session.shots[0])
        files.append(shot_gif(run_dir, hit))
        summary["gif_shot"] = hit.index
    summary["files"] = files + ["summary.json"] + (["dataset/"] if record else [])
    atomic_write_json(run_dir / "summary.json", json_safe(summary))
    return DemoResult(run_dir, summary, files, session)


def _abandon(run_dir: Path) -> None:
    """An interrupted run: its folder goes if nothing was written in it, else it is marked incomplete."""
    try:
        if not any(run_dir.iterdir()):
            run_dir.rmdir()
        else:
            atomic_write_json(run_dir / "INCOMPLETE.json", {"incomplete": True,
                                                            "why": "the run was interrupted before its summary"})
    except OSError:
        pass


def _fmt(v, pct: bool = True) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.0f} %" if pct else f"{v:.1f}"


def print_demo(result: DemoResult) -> None:
    from rich.console import Console
    from rich.table import Table

    s = result.summary
    t = Table(title=f"{s['valid_shots']} valid shots, {s['scenario']}, backend {s['backend']}, "
                    f"predictor {s['predictor']}" + ("" if s.get("system2", "none") == "none"
                                                     else f" + System 2 ({s['system2']})")
                    + f", stroke {s.get('policy', 'fixed')}")
    for col in ("target", "shots", "hit", "returned", "<= 30 cm", "<= 20 cm", "<= 10 cm", "off centre mm"):
        t.add_column(col, justify="right")
    rows = [("all", s)] + list(s["by_target"].items())
    for name, m in rows:
        t.add_row(name, str(m["valid_shots"]), _fmt(m["hit_rate"]), _fmt(m["return_rate"]), _fmt(m["success_30cm"]),
                  _fmt(m["success_20cm"]), _fmt(m["success_10cm"]), _fmt(m["contact_mae_mm"], pct=False))
    t.caption = "off centre: the mean distance of the contact from the paddle's centre (truth)"
    con = Console()
    con.print(t)
    fails = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in s["failures"].items() if v)
    con.print(f"failures: {fails or 'none'}" + (f"; serve faults (left out of the rates): {s['serve_faults']}"
                                                  if s["serve_faults"] else ""))
    aim = s["aim_error_mm"]
    if aim["n"]:
        con.print(f"aim error at the hitting plane (committed prediction vs truth): "
                  f"lateral {aim['mae_lateral']:.1f} mm, vertical {aim['mae_vertical']:.1f} mm (MAE, {aim['n']} shots)")
    sp = s["spike_labels"]
    if sp["contacts"]:
        mae = sp["mae_mm"]
        con.print(f"spike camera: {sp['measured']} of {sp['contacts']} contacts "
                  f"measured, {sp['missed_window']} outside the window"
                  + (f"; the spike measurement's own error against the truth, MAE {mae[0]:.2f} / {mae[1]:.2f} mm "
                     "(x / y)" if mae else ""))
    tm = s["timing"]
    con.print(f"per frame {tm['frame_compute_ms']['p50']:.2f} ms (p99 {tm['frame_compute_ms']['p99']:.2f}), "
              f"per EGM cycle {tm['cycle_compute_ms']['p99']:.3f} ms p99, overruns {tm['frame_overruns']} frames / "
              f"{tm['cycle_overruns']} cycles; simulated {tm['simulated_s']:.1f} s in {tm['loop_wall_s']:.1f} s")
    safety = s.get("safety", {})
    late = tm.get("late_ticks", 0)
    if s["backend"] != "sim" and (late or tm["cycle_overruns"]):
        ticks = max(1, round(1000 * tm["simulated_s"]))
        con.print(f"[bold red]real-time deadlines missed:[/] {late} of {ticks} 1 ms ticks started late "
                  f"({100 * late / ticks:.1f} %), {tm['cycle_overruns']} EGM cycles late, "
                  f"{safety.get('watchdog_holds', 0)} watchdog holds. This machine could not keep real time: these "
                  "results do not stand for the robot (use the sim backend, or a faster machine).")
    gate = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in safety.items() if v and k in _GATE_EVENTS)
    if gate:
        con.print(f"safety gate: {gate}")
    loud = {k: v for k, v in safety.items() if v and k in _EGM_FAULTS}
    if loud:  # a foreign peer, a refused restart or a tracking hold is a fault, said plainly
        con.print("[bold red]EGM faults:[/] " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in loud.items()))
    if s.get("policy") != "planner":
        con.print("aiming: the model-based stroke planner with the physics predictor and its System 2 placed "
                  "96.9 % of its returns within 30 cm on 386 held-out shots (spikepingpong eval --policy planner "
                  "--predictor physics --system2 shipped --shots 200 --seed 10300, and --seed 10400; "
                  "docs/architecture.md, 'Stroke policies')")
    con.print(f"wrote {result.run_dir} ({', '.join(s['files'])}) in {s['wall_time_s']:.0f} s")


_GATE_EVENTS = ("rejected_nonfinite", "clamped_limits", "blocked_envelope", "watchdog_holds")
_EGM_FAULTS = ("foreign", "restarts_refused", "implausible", "tracking_holds", "tracking_returns", "malformed")
