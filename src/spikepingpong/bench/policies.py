"""`spikepingpong bench policies`: the time each learned or planned decision takes, batch 1, on one core.

The contexts are real: a few launcher shots run through the loop with the physics predictor, and every
context a stroke policy was asked about is kept (the ball's states, the joints, the hit point, the
EKF's spin). Each method then decides on all of them, after a warm-up, in one run so that the
ratios between them mean something on
a noisy machine: IMPACT (shipped, or the default shape untrained if none ships: the cost depends on the
shape only), the model-based stroke planner (the incoming flight, the solve and the reach check),
System 2 and the RNN hit predictor. The paper's figures (RTX 4090) are printed beside ours.
"""

from __future__ import annotations

import time

import numpy as np

# The paper's inference times (ms per decision, RTX 4090): IMPACT, ACT, Diffusion Policy (DDIM, 10 steps).
PAPER_MS = {"impact": 0.407, "act": 7.15, "dp": 25.18}
TARGETS = {"impact_p50_ms": 0.1, "planner_p50_ms": 2.0, "system2_p99_ms": 0.1}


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


def _time(fn, items, repeat: int) -> np.ndarray:
    dt = []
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

    if SHIPPED["onehot"].is_file():
        return ImpactPolicy(SHIPPED["onehot"]), "shipped"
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


def run(shots: int = 6, seed: int = 0, repeat: int = 5) -> dict:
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
    base = out["impact"]["p50_ms"]
    for k in ("impact", "planner", "system2", "rnn"):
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
    out.append(("contexts", f"{r['contexts']} from {r['shots']} launcher shots", "ACT and Diffusion Policy: not built "
                                                                                 "yet"))
    return out
