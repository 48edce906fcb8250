"""`spikepingpong bench loop`: the runtime loop's compute, measured inside real sessions.

Launcher shots run through the whole pipeline on the `sim` backend (rendered frames, the classical
detector, the EMA filter and System 1, the strike planner, the simulated arm). Per camera frame:
perception and prediction (detector to hit point) on its own, and with the strike planning the
frame triggered; per 4 ms EGM cycle: the controller's compute; and the simulated time against the
loop's wall time. The same shots are then run with the physics predictor (EKF on p, v, w), whose
per-frame cost is the price of its accuracy.

Compute is not free in these sessions: each decision acts only after its latency on the simulated
clock (the controller's ComputeModel, declared per component). The bench prints the latency charged
per decision beside what this machine measured for the same parts (p90), so a stale declaration shows.
"""

from __future__ import annotations

import numpy as np

from spikepingpong.runtime.controller import ControllerConfig
from spikepingpong.runtime.session import SessionConfig, run_session

TARGETS = {"perceive_p99_ms": 2.0, "cycle_p99_ms": 0.5}
FRAME_PERIOD_MS = 1000.0 / 60.0


def _session(shots: int, seed: int, predictor: str) -> dict:
    res = run_session(SessionConfig(shots=shots, seed=seed, spike=False, measure_spikes=False,
                                    controller=ControllerConfig(predictor=predictor)))
    frames = [f for s in res.shots for f in s.run.frames]
    perceive = 1000 * np.array([f.perceive_s for f in frames])
    total = 1000 * np.array([f.compute_s for f in frames])
    cycles = 1000 * np.concatenate([np.asarray(s.run.cycles.compute_s) for s in res.shots])
    # plans, and apart the frames whose plan was a late correction (a re-plan attempt that failed, then the
    # correction)
    planning = np.array([f.compute_s - f.perceive_s for f in frames if f.new_plan and not f.late_correction]) * 1000
    correcting = np.array([f.compute_s - f.perceive_s for f in frames if f.late_correction]) * 1000
    charged = np.array([f.charged_s for f in frames if f.new_plan]) * 1000
    cm = res.config.controller.compute
    t = res.summary["timing"]
    return {
        "compute": {"mode": cm.mode, "declared_perceive_ms": 1000 * (cm.perceive_system1_s if predictor == "system1"
                                                                    else cm.perceive_physics_s),
                    "declared_plan_ms": 1000 * cm.plan_s,
                    "measured_perceive_p90_ms": float(np.percentile(perceive, 90)),
                    "measured_plan_p90_ms": float(np.percentile(planning, 90)) if planning.size else None,
                    "declared_correction_ms": 1000 * (cm.plan_s + cm.correct_s),
                    "measured_correction_p90_ms": float(np.percentile(correcting, 90)) if correcting.size else None,
                    "corrections": int(correcting.size),
                    "charged_per_decision_ms": {"p50": float(np.percentile(charged, 50)) if charged.size else None,
                                                "max": float(charged.max()) if charged.size else None}},
        "frames": len(frames), "cycles": int(cycles.size),
        "perceive_ms": {"p50": float(np.percentile(perceive, 50)), "p99": float(np.percentile(perceive, 99)),
                        "max": float(perceive.max())},
        "frame_total_ms": {"p50": float(np.percentile(total, 50)), "p99": float(np.percentile(total, 99)),
                           "max": float(total.max())},
        "cycle_ms": {"p50": float(np.percentile(cycles, 50)), "p99": float(np.percentile(cycles, 99)),
                     "max": float(cycles.max())},
        "frame_overruns": int((total > FRAME_PERIOD_MS).sum()), "cycle_overruns": int((cycles > 4.0).sum()),
        "simulated_s": t["simulated_s"], "loop_wall_s": t["loop_wall_s"], "real_time_factor": t["real_time_factor"],
        "hit_rate": res.summary["hit_rate"],
    }


def system2_timing(calls: int = 3000) -> dict:
    """System 2's inference per call (batch 1, the compiled forward pass), after warm-up: the shipped model, or
    the default shape with random weights if none is shipped (the cost depends on the shape only)."""
    import time
    from dataclasses import replace

    from spikepingpong.perception.ema import HISTORY
    from spikepingpong.perception.system2 import (
        DECLARED_LATENCY_S,
        SHIPPED,
        System2Config,
        System2Correction,
        System2Model,
    )
    from spikepingpong.runtime.controller import StrokeContext

    path = SHIPPED["system1"]
    if path.is_file():
        model, source = System2Model(path), "shipped"
    else:
        import tempfile
        from pathlib import Path

        from spikepingpong.training.system2 import Samples, build_net, normaliser, save

        cfg = replace(System2Config(), dropout=0.0)
        net = build_net(cfg)
        rng = np.random.default_rng(0)
        n, k = 8, HISTORY
        s = Samples(rng.normal(size=(n, k, 3)), rng.normal(size=(n, k, 3)), np.ones((n, k), bool),
                    rng.normal(size=(n, 3)), rng.normal(size=(n, 2)), np.zeros((n, 2)), np.zeros((n, 2), int),
                    np.array(["train"] * n))
        w = {k2: v.detach().numpy() for k2, v in net.state_dict().items()}
        w.update({"norm." + k2: v for k2, v in normaliser(s).items()})
        tmp = Path(tempfile.mkdtemp()) / "s2.npz"
        save(tmp, w, cfg, {})
        model, source = System2Model(tmp), "untrained (default shape)"
    corr = System2Correction(model)
    rng = np.random.default_rng(1)
    ctx = StrokeContext(rng.normal(size=(HISTORY, 3)), rng.normal(size=(HISTORY, 3)), HISTORY, np.zeros(6), "A",
                        np.array([0.0, -1.1, 0.2]), 0.3, 0.0)
    for _ in range(200):
        corr(ctx)
    dt = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        corr(ctx)
        dt[i] = time.perf_counter() - t0
    ms = 1000 * dt
    return {"model": source, "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "declared_ms": 1000 * DECLARED_LATENCY_S, "target_p99_ms": 0.1}


def realtime(shots: int = 3, seed: int = 0) -> dict:
    """The sim-egm backend (the wall clock, the fake EGM controller over loopback, frames rendered in a
    renderer process): its real-time factor and the share of 1 ms ticks that started more than 4 ms late."""
    res = run_session(SessionConfig(shots=shots, seed=seed, backend="sim-egm", spike=False, measure_spikes=False))
    t = res.summary["timing"]
    ticks = max(1, round(1000 * t["simulated_s"]))
    return {"shots": shots, "real_time_factor": t["real_time_factor"], "late_ticks": t["late_ticks"], "ticks": ticks,
            "late_share": t["late_ticks"] / ticks, "cycle_overruns": t["cycle_overruns"],
            "target_late_share": 0.01, "target_real_time_factor": 1.0}


def run(shots: int = 10, seed: int = 0) -> dict:
    return {"shots": shots, "system1": _session(shots, seed, "system1"), "physics": _session(shots, seed, "physics"),
            "system2": system2_timing(), "sim_egm": realtime(), "targets": TARGETS}


def rows(r: dict) -> list[tuple[str, str, str]]:
    s, p, t = r["system1"], r["physics"], r["targets"]

    def pct(d: dict) -> str:
        return f"p50 {d['p50']:.2f} / p99 {d['p99']:.2f} ms"

    return [
        (f"perception + prediction per frame ({s['frames']} frames, classical, System 1)", pct(s["perceive_ms"]),
         f"target p99 <= {t['perceive_p99_ms']:.0f} ms"),
        ("... with the strike planning the frame triggered", pct(s["frame_total_ms"]),
         f"frame period {FRAME_PERIOD_MS:.1f} ms; {s['frame_overruns']} frames over it"),
        (f"controller per 4 ms EGM cycle ({s['cycles']} cycles)", pct(s["cycle_ms"]),
         f"target p99 <= {t['cycle_p99_ms']} ms; {s['cycle_overruns']} cycles over 4 ms"),
        ("sim backend speed", f"{s['real_time_factor']:.2f} x real time",
         f"{s['simulated_s']:.1f} s simulated in {s['loop_wall_s']:.1f} s (reported)"),
        (f"sim-egm backend ({r['sim_egm']['shots']} shots, wall clock, renderer process)",
         f"{r['sim_egm']['real_time_factor']:.3f} x real time, {100 * r['sim_egm']['late_share']:.1f} % of ticks late",
         f"target >= 1.0 x, <= {100 * r['sim_egm']['target_late_share']:.0f} % late; "
         f"{r['sim_egm']['late_ticks']} of {r['sim_egm']['ticks']} ticks"),
        ("perception + prediction per frame, physics predictor (EKF)", pct(p["perceive_ms"]),
         f"{p['perceive_ms']['p50'] / s['perceive_ms']['p50']:.1f} x System 1's median"),
        ("hit rate on these shots: System 1 / physics predictor", f"{s['hit_rate']:.0%} / {p['hit_rate']:.0%}",
         "(what the extra compute buys)"),
        (f"System 2 per call, batch 1, compiled forward pass ({r['system2']['model']})",
         f"p50 {r['system2']['p50_ms']:.3f} / p99 {r['system2']['p99_ms']:.3f} ms",
         f"target p99 <= {r['system2']['target_p99_ms']} ms; charged {r['system2']['declared_ms']:.2f} ms a call"),
    ] + [
        (f"latency charged per decision, {name} (simulated clock, {d['compute']['mode']})",
         f"p50 {d['compute']['charged_per_decision_ms']['p50']:.2f} ms",
         f"declared perception {d['compute']['declared_perceive_ms']:.2f} + planning "
         f"{d['compute']['declared_plan_ms']:.2f} ms; measured here p90 {d['compute']['measured_perceive_p90_ms']:.2f}"
         f" + {d['compute']['measured_plan_p90_ms'] or 0:.2f} ms")
        for name, d in (("System 1", s), ("physics", p)) if d["compute"]["charged_per_decision_ms"]["p50"] is not None
    ] + [
        (f"a late correction's frame beyond perception, {name} ({d['compute']['corrections']} frames)",
         f"p90 {d['compute']['measured_correction_p90_ms']:.2f} ms measured",
         f"declared {d['compute']['declared_correction_ms']:.2f} ms (the failed re-plan and the correction)")
        for name, d in (("System 1", s), ("physics", p)) if d["compute"]["measured_correction_p90_ms"] is not None
    ]
