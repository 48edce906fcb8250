"""`spikepingpong bench policies`: the time each learned or planned decision takes, batch 1, on one core.

The contexts are real: a few launcher shots run through the loop with the physics predictor, and every
context a stroke policy was asked about is kept (the ball's states, the joints, the hit point, the
EKF's spin). Each method then decides on all of them, after a warm-up, in one run so that the
ratios between them mean something on
a noisy machine: IMPACT (shipped, or the default shape untrained if none ships: the cost depends on the
shape only), the model-based stroke planner (the incoming flight, the solve and the reach check),
System 2, the RNN hit predictor, and ACT and Diffusion Policy (DDIM, 10 steps): at the literature's sizes
(ACT dim 512, feed-forward 3200, 4 + 1 layers; the U-Net's down dims 256 / 512 / 1024), untrained, as
the paper compares them, and as shipped (smaller: see their model cards), where they ship. `--device
cuda` runs the two torch baselines on the GPU. The paper's figures (RTX 4090) are printed beside ours.
"""

from __future__ import annotations

import gc
import time
from contextlib import contextmanager

import numpy as np

# The paper's inference times (ms per decision, RTX 4090): IMPACT, ACT, Diffusion Policy (DDIM, 10 steps).
PAPER_MS = {"impact": 0.407, "act": 7.15, "dp": 25.18}
TARGETS = {"impact_p50_ms": 0.1, "planner_p50_ms": 2.0, "system2_p99_ms": 0.1, "act_ratio": 50, "dp_ratio": 200}


def _contexts(shots: int, seed: int) -> list[list]:
    """Every StrokeContext a policy was asked about in `shots` launcher shots, grouped by shot."""
    from spikepingpong.control.planner import StrokePlanner
    from spikepingpong.runtime import session as S
    from spikepingpong.runtime.controller import ControllerConfig

    shots_ctx: list[list] = []

    class Recorder(StrokePlanner):  # asked at every re-plan, as the planner and IMPACT are
        def __call__(self, ctx):
            shots_ctx[-1].append(ctx)
            return super().__call__(ctx)

        def reset(self, rng=None) -> None:
            shots_ctx.append([])
            super().reset(rng)

    make = S.make_policy
    S.make_policy = lambda spec, c: Recorder()
    try:
        S.run_session(S.SessionConfig(shots=shots, seed=seed, stroke="planner", spike=False, measure_spikes=False,
                                      controller=ControllerConfig(predictor="physics")))
    finally:
        S.make_policy = make
    return [c for c in shots_ctx if c]


@contextmanager
def _gc_paused():
    """Python's cyclic garbage collector paused while timing, as `timeit` does: a collection pass that lands
    in one call says nothing about the method (a real-time loop freezes or schedules it)."""
    was = gc.isenabled()
    gc.collect()  # the set-up's garbage collected first, so that every run starts alike
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _time(fn, items, repeat: int) -> np.ndarray:
    """ms per call of fn on each item, `repeat` rounds, the collector paused."""
    dt = []
    with _gc_paused():
        for _ in range(repeat):
            for it in items:
                t0 = time.perf_counter()
                fn(it)
                dt.append(time.perf_counter() - t0)
    return 1000 * np.asarray(dt)


def _stats(ms: np.ndarray, params: int, what: str) -> dict:
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)), "params": int(params),
            "device": "cpu (1 core)", "calls": int(ms.size), "model": what}


def _impact():
    from spikepingpong.perception.impact import SHIPPED, ImpactModel, ImpactPolicy

    # the default with System 1 first (the paper-label one: its 3-output twin); one network shape for all three
    for name in ("hindsight-ekf", "hindsight", "onehot"):
        if SHIPPED[name].is_file():
            return ImpactPolicy(SHIPPED[name]), f"shipped {SHIPPED[name].stem}"
    import tempfile
    from pathlib import Path

    from spikepingpong.perception.impact import ImpactConfig
    from spikepingpong.training.impact import build_net, save

    cfg = ImpactConfig(dropout=0.0)
    w = {k: v.detach().numpy() for k, v in build_net(cfg).state_dict().items()}
    w.update({"norm." + k: v for k, v in {"p_min": np.zeros(3), "p_span": np.ones(3), "v_mean": np.zeros(3),
                                          "v_std": np.ones(3), "q_mean": np.zeros(6), "q_std": np.ones(6),
                                          "y_mean": np.zeros(3), "y_std": np.ones(3)}.items()})
    path = Path(tempfile.mkdtemp()) / "impact.npz"
    save(path, w, cfg, {})
    return ImpactPolicy(ImpactModel(path)), "untrained (default shape)"


def _chunk_model(kind: str, literature: bool, device: str):
    """(ChunkModel, what): the literature-sized ACT or Diffusion Policy with untrained weights (its cost
    depends on its shape only), or the shipped (smaller, trained) one; None where none ships."""
    import tempfile
    from dataclasses import replace
    from pathlib import Path

    from spikepingpong.models import chunk_policy as CP

    if not literature:  # kind: a shipped name (act, act-vision, dp, dp-vision)
        path = CP.SHIPPED[kind]
        return (CP.ChunkModel(path, device=device), "shipped") if path.is_file() else (None, "")
    import torch

    base = CP.config_for(kind, {})
    lit = __import__(f"spikepingpong.models.{'act' if kind == 'act' else 'diffusion'}", fromlist=["LITERATURE"])
    cfg = replace(base, **lit.LITERATURE)
    torch.manual_seed(0)
    net = CP.build(kind, cfg)
    k = cfg.k
    norm = {"p_min": np.zeros(3), "p_span": np.ones(3), "v_mean": np.zeros(3), "v_std": np.ones(3),
            "q_mean": np.zeros(6), "q_std": np.ones(6)}
    norm.update({"a_mean": np.zeros(6), "a_std": np.ones(6)} if kind == "act" else
                {"a_min": -np.ones(6), "a_max": np.ones(6)})
    with tempfile.TemporaryDirectory() as tmp:  # 0.2-0.3 GB at these sizes: loaded, then removed
        path = Path(tmp) / f"{kind}.npz"
        CP.save(path, kind, cfg, {n: v.detach().numpy() for n, v in net.state_dict().items()}, norm, {"k": k})
        return CP.ChunkModel(path, device=device), "untrained, the literature's size"


def _time_chunk(model, contexts: list, calls: int) -> np.ndarray:
    import torch

    g = torch.Generator().manual_seed(0)
    items = [contexts[i % len(contexts)] for i in range(calls)]
    w, h = model.config.image_size
    image = np.full((h, w, 3), 90, np.uint8) if model.config.vision else None  # the cost depends on its size only

    def one(c):
        model.predict(c.positions, c.velocities, c.mask, c.q, c.target, image, g)
        if model.device != "cpu":
            torch.cuda.synchronize()

    for c in items[:3]:
        one(c)  # warm-up
    return _time(one, items, 1)


def run(shots: int = 6, seed: int = 0, repeat: int = 20, device: str = "cpu", chunk_calls: int = 40) -> dict:
    from spikepingpong.control.planner import StrokePlanner
    from spikepingpong.perception.rnn import SHIPPED as RNN_PATH
    from spikepingpong.perception.rnn import RnnHitModel
    from spikepingpong.perception.system2 import SHIPPED as S2_PATH
    from spikepingpong.perception.system2 import System2Correction

    groups = _contexts(shots, seed)
    flat = [c for g in groups for c in g]
    out: dict = {"contexts": len(flat), "shots": len(groups), "paper_ms": PAPER_MS, "targets": TARGETS}

    impact, what = _impact()
    impact(flat[0])  # warm-up (the kernels were compiled, or loaded from numba's cache, by the context run)
    n_params = sum(int(np.size(v)) for w in impact.model.weights.values() for v in w.values())
    out["impact"] = _stats(_time(impact, flat, repeat), n_params, what)

    planner = StrokePlanner()
    planner(flat[0])

    per_decision = []  # a shot's decisions in order: each solve starts from the last, as in the loop
    with _gc_paused():
        for _ in range(repeat):
            for g in groups:
                planner.reset()
                for c in g:
                    t = time.perf_counter()
                    planner(c)
                    per_decision.append(time.perf_counter() - t)
    out["planner"] = _stats(1000 * np.asarray(per_decision), 0, "model-based (no weights)")

    if S2_PATH["system1"].is_file():
        s2 = System2Correction(S2_PATH["system1"])
        s2(flat[0])
        out["system2"] = _stats(_time(s2, flat, repeat), sum(int(np.size(v)) for v in s2.model.weights.values()),
                                "shipped")
    if RNN_PATH.is_file():
        rnn = RnnHitModel(RNN_PATH)

        def rnn_call(c):
            return rnn.predict(c.positions[None], c.velocities[None], c.mask[None])

        rnn_call(flat[0])
        out["rnn"] = _stats(_time(rnn_call, flat, repeat), sum(int(np.size(v)) for v in rnn.w.values()),
                            "shipped")
    device_name = "cpu (1 core)"
    if device == "cuda":
        import torch

        device_name = f"cuda ({torch.cuda.get_device_name(0)})"
    for kind in ("act", "dp"):
        model, what = _chunk_model(kind, True, device)
        params = sum(int(p.numel()) for p in model.net.parameters())
        out[kind] = {**_stats(_time_chunk(model, flat, chunk_calls), params, f"{what} (state only)"),
                     "device": device_name}
        if kind == "dp":
            out[kind]["model"] += f", DDIM {model.config.infer_steps} steps"
        for name in (kind, f"{kind}-vision"):
            shipped, _ = _chunk_model(name, False, device)
            if shipped is not None:
                params = sum(int(p.numel()) for p in shipped.net.parameters())
                what = "shipped, with vision" if shipped.config.vision else "shipped, state only"
                out[f"{name.replace('-', '_')}_shipped"] = {
                    **_stats(_time_chunk(shipped, flat, chunk_calls), params, what), "device": device_name}
    base = out["impact"]["p50_ms"]
    for k in ("impact", "planner", "system2", "rnn", "act", "dp", "act_shipped", "dp_shipped", "act_vision_shipped",
              "dp_vision_shipped"):
        if k in out:
            out[k]["ratio_to_impact"] = out[k]["p50_ms"] / base if base > 0 else None
    return out


def rows(r: dict) -> list[tuple[str, str, str]]:
    t = r["targets"]

    def cell(d: dict) -> str:
        return f"p50 {d['p50_ms']:.3f} / p99 {d['p99_ms']:.3f} ms"

    out = [(f"IMPACT per decision ({r['impact']['model']}, {r['impact']['params']} parameters)", cell(r["impact"]),
            f"target p50 <= {t['impact_p50_ms']} ms; paper {r['paper_ms']['impact']} ms (RTX 4090)"),
           ("stroke planner per decision (incoming flight, LM solve, reach check)", cell(r["planner"]),
            f"target p50 <= {t['planner_p50_ms']} ms; {r['planner']['ratio_to_impact']:.0f} x IMPACT")]
    if "system2" in r:
        out.append(("System 2 per call", cell(r["system2"]), f"target p99 <= {t['system2_p99_ms']} ms; "
                                                              f"{r['system2']['ratio_to_impact']:.1f} x IMPACT"))
    if "rnn" in r:
        out.append(("RNN hit predictor per call", cell(r["rnn"]), f"{r['rnn']['ratio_to_impact']:.1f} x IMPACT"))
    for k, name, paper in (("act", "ACT", "act"), ("dp", "Diffusion Policy", "dp")):
        if k in r:
            d = r[k]
            out.append((f"{name} per decision ({d['model']}, {d['params']:,} parameters, {d['device']})", cell(d),
                        f"{d['ratio_to_impact']:.0f} x IMPACT (target >= {t[k + '_ratio']}); paper "
                        f"{r['paper_ms'][paper]} ms, {r['paper_ms'][paper] / r['paper_ms']['impact']:.0f} x"))
        for key in (f"{k}_shipped", f"{k}_vision_shipped"):
            if key in r:
                d = r[key]
                out.append((f"{name} ({d['model']}, {d['params']:,} parameters, {d['device']})", cell(d),
                            f"{d['ratio_to_impact']:.0f} x IMPACT"))
    out.append(("contexts", f"{r['contexts']} from {r['shots']} launcher shots", "batch 1, after a warm-up"))
    return out
