"""`spikepingpong eval`: one command that measures a configuration (policy, predictor, System 2, scenario).

Shots aim at A, B, C, D in turn, or (`sequence`) in the paper's random-target task: 25 per region in a
seeded random order for every 100 shots. The summary is the demo's (`hit_rate`, `return_rate`,
`success_30cm`, `success_20cm`, `success_10cm`, `contact_mae_mm`, `by_target` with the same keys,
`failures`), plus the mean landing distance to the target over the returns that landed on the
opponent's half, and a 95 % Wilson interval on each rate. Seeds are used as given; a seed that a shipped
model was trained on is named in `warnings` (such a figure is not a held-out result).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.strike import StrikeConfig
from spikepingpong.runtime.controller import ControllerConfig
from spikepingpong.runtime.session import SessionConfig, run_session

RATES = ("hit_rate", "return_rate", "success_30cm", "success_20cm", "success_10cm")
# The paper's real-robot figures for IMPACT with System 1 + System 2 (single target, within 30 and 20 cm,
# per region A-D; the 100-shot random sequence), and the 10 cm figure.
PAPER = {
    "impact": {"success_30cm": 0.92, "success_20cm": 0.70, "success_10cm": 0.31,
               "by_target_30cm": {"A": 0.91, "B": 0.93, "C": 0.92, "D": 0.93}, "sequence_30cm": 0.78},
    # the baselines, single target and sequence within 30 cm, without and with vision (the paper's tables 3
    # and 4: ACT rises from 12 % with raw vision to 19 % without it; DP 3 % with, 6 % without)
    "act": {"success_30cm": 0.19, "sequence_30cm": 0.15},
    "act-vision": {"success_30cm": 0.12, "sequence_30cm": 0.08},
    "dp": {"success_30cm": 0.06, "sequence_30cm": 0.02},
    "dp-vision": {"success_30cm": 0.03, "sequence_30cm": 0.01},
}


@dataclass(frozen=True)
class EvalConfig:
    policy: str = "planner"  # a SessionConfig stroke policy: fixed, planner, impact..., act..., dp... or a path
    predictor: str = "physics"
    system2: str = "none"
    scenario: str = "launcher-center-v0"
    shots: int = 100
    seed: int = 8000
    sequence: bool = False
    spike: bool = False  # the spike camera's window (System 2's labels): not needed to evaluate a policy
    follow_through_s: float = 0.0  # StrikeConfig.follow_through_s: the swing's contact velocity kept past the hit
    camera: str = "rendered"  # SessionConfig.camera: rendered frames, or the camera model
    side_timing: bool = True  # ControllerConfig.side_timing: under System 1, an EKF-state stroke's plans meet the
    # ball at the time that EKF gives

    def __post_init__(self) -> None:
        if self.shots < 1:
            raise ValueError(f"shots: expected at least 1, got {self.shots}")


def targets_for(shots: int, seed: int, sequence: bool) -> str:
    """The region aimed at by each shot: ABCD in turn, or the paper's sequence (every 100 shots hold 25 of
    each region, in a random order drawn from the seed)."""
    if not sequence:
        return "".join(C.TARGET_NAMES[i % 4] for i in range(shots))
    rng = np.random.default_rng([seed, 100])
    out: list[str] = []
    while len(out) < shots:
        block = np.repeat(np.array(C.TARGET_NAMES), 25)
        rng.shuffle(block)
        out.extend(block.tolist())
    return "".join(out[:shots])


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float] | None:
    """The 95 % Wilson score interval of a rate k / n (None when n = 0)."""
    if n <= 0:
        return None
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


def _intervals(m: dict) -> dict:
    n = m["valid_shots"]
    return {k: wilson(int(round(m[k] * n)), n) for k in RATES if m.get(k) is not None}


def _landing_distance(rows: list[dict]) -> float | None:
    d = [r["truth"]["distance_to_target_m"] for r in rows if r["truth"]["distance_to_target_m"] is not None]
    return float(np.mean(d)) if d else None


# seeds this project's own development looked at to choose something (the planner's settings, the
# follow-through): figures on them are not held-out results either
DEVELOPMENT_SEEDS = {9100: "the development seed the stroke planner and the follow-through were tuned on",
                     9200: "a development seed the planner's net band and the hindsight IMPACT were chosen on",
                     9300: "the development seed the late corrections and the side EKF's hit time were chosen on"}


def overlapping_seeds(seed: int) -> list[str]:
    """Warnings for a seed some shipped model was trained on, or that development chose settings on."""
    from spikepingpong.training.system2 import training_seeds

    seeds = training_seeds()
    try:
        from spikepingpong.perception.impact import shipped_training_seeds

        seeds |= shipped_training_seeds()
        from spikepingpong.models.chunk_policy import shipped_training_seeds as chunk_seeds

        seeds |= chunk_seeds()
    except ImportError:  # torch-free installs have no IMPACT
        pass
    if seed in seeds:
        return [f"seed {seed} is a session seed a shipped model was trained on: these are not held-out figures"]
    if seed in DEVELOPMENT_SEEDS:
        return [f"seed {seed} is {DEVELOPMENT_SEEDS[seed]}: these are not held-out figures"]
    return []


def evaluate(cfg: EvalConfig, progress=None, executor=None, pending: Path | str | None = None,
             resume: bool = False) -> dict:
    """Run the configuration; the summary (JSON-ready) with the intervals, the landing distance and the
    warnings. `progress(i, shot)` after each shot; `executor` where the shots run (runtime/parallel.py);
    `pending` keeps the finished shots until the end, so that `resume` finishes a run cut short."""
    targets = targets_for(cfg.shots, cfg.seed, cfg.sequence)
    session = SessionConfig(shots=cfg.shots, seed=cfg.seed, scenario=cfg.scenario, spike=cfg.spike,
                            measure_spikes=cfg.spike, stroke=cfg.policy, targets=targets, system2=cfg.system2,
                            camera=cfg.camera,
                            controller=ControllerConfig(predictor=cfg.predictor, side_timing=cfg.side_timing,
                                                        strike=StrikeConfig(follow_through_s=cfg.follow_through_s)))
    res = run_session(session, progress=progress, executor=executor, pending=pending, resume=resume)
    s = dict(res.summary)
    rows = s["per_shot"]
    s.update({"job": "eval", "policy": cfg.policy, "predictor": cfg.predictor, "sequence": cfg.sequence,
              "camera": cfg.camera,
              "follow_through_s": cfg.follow_through_s, "side_timing": cfg.side_timing,
              "intervals_95": _intervals(s), "landing_distance_m": _landing_distance(rows),
              "warnings": overlapping_seeds(cfg.seed), "paper": PAPER})
    for t, m in s["by_target"].items():
        m["intervals_95"] = _intervals(m)
        m["landing_distance_m"] = _landing_distance([r for r in rows if r["target"] == t])
    s["_session"] = res  # for the plots; dropped before writing
    return s


def write(out: Path | str, summary: dict) -> list[str]:
    """summary.json and the landing picture into `out` (made if new); the files written."""
    from spikepingpong.atomic import json_safe
    from spikepingpong.runtime.plots import plot_landings
    from spikepingpong.runtime.runs import atomic_write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    session = summary.get("_session")
    files = [] if session is None else [plot_landings(out, session.shots, title=_title(summary))]
    data = {k: v for k, v in summary.items() if k != "_session"}
    data["files"] = files + ["summary.json"]
    atomic_write_json(out / "summary.json", json_safe(data))
    return data["files"]


def _title(s: dict) -> str:
    sys2 = "" if s.get("system2", "none") == "none" else " + System 2"
    return f"{s['policy']} stroke, {s['predictor']}{sys2}: {s['valid_shots']} shots, seed {s['seed']}"
