"""`spikepingpong eval contact`: the paper's table "Ball Hittable Position Prediction Error".

Every hit-point predictor runs the same launcher shots (the same seeds, so the comparison is paired)
through the whole simulated loop, and the contact offset on the paddle is read where the ball met the
face: the simulator's exact contact point in the paddle's face frame (the spike camera measures the same
quantity to about 0.5 mm; the truth is used here so that the figure is the predictor's alone). A shot
the arm did not reach counts against the hit rate, not the error.

The seeds should be ones no training used: the default (7000) is far from the data seeds the shipped
models were trained on, and `eval contact` warns about a seed found in the shipped System 2's or RNN's
model card (their training sessions' seeds).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# The paper's table (real robot; mm): System 1, System 1 + System 2, the RNN-based method.
PAPER = {
    "system1": {"mae_mm": 44.13, "rmse_mm": 50.62},
    "system1+system2": {"mae_mm": 12.34, "mae_lateral_mm": 9.87, "mae_vertical_mm": 14.82},
    "rnn": {"mae_mm": 22.80},
}
DEFAULT_SEED = 7000


@dataclass(frozen=True)
class Row:
    """One predictor configuration: the hit predictor and its System 2 ('none', 'shipped' or a path)."""

    name: str
    predictor: str
    system2: str


ROWS = (Row("system1", "system1", "none"), Row("system1+system2", "system1", "shipped"), Row("rnn", "rnn", "none"),
        Row("physics", "physics", "none"), Row("physics+system2", "physics", "shipped"))


def available(rows: tuple[Row, ...] = ROWS) -> tuple[list[Row], dict[str, str]]:
    """(rows that can run, {name: why not} for the others: a System 2 with no shipped model)."""
    from spikepingpong.perception.rnn import SHIPPED as RNN
    from spikepingpong.perception.system2 import SHIPPED

    ok, missing = [], {}
    for r in rows:
        if r.system2 == "shipped" and not SHIPPED[r.predictor].is_file():
            missing[r.name] = f"no shipped System 2 model for the {r.predictor} predictor"
        elif r.predictor == "rnn" and not RNN.is_file():
            missing[r.name] = "no shipped RNN hit predictor"
        else:
            ok.append(r)
    return ok, missing


def contact_errors(offsets_mm: np.ndarray, hits: int, shots: int) -> dict:
    """The table's columns from the contact offsets (n, 2) mm of the shots that were hit."""
    from spikepingpong.training.system2 import errors_mm

    out = errors_mm(offsets_mm, np.zeros_like(offsets_mm)) if len(offsets_mm) else {
        k: None for k in ("mae_mm", "rmse_mm", "mae_lateral_mm", "mae_vertical_mm", "rmse_lateral_mm",
                          "rmse_vertical_mm")} | {"n": 0}
    out["hit_rate"] = hits / shots if shots else None
    return out


def run(shots: int = 200, seed: int = DEFAULT_SEED, rows: tuple[Row, ...] = ROWS,
        progress: Callable[[str, object], None] | None = None, executor=None) -> dict:
    """Every available row on the same `shots` shots of `seed`; JSON-ready, the paper's rows under 'paper'.
    progress(row name, shot) after each shot; `executor` where the shots run (runtime/parallel.py)."""
    from spikepingpong.runtime.controller import ControllerConfig
    from spikepingpong.runtime.session import SessionConfig, run_session

    ok, missing = available(rows)
    result: dict = {"shots": shots, "seed": seed, "paper": PAPER, "not_run": missing,
                    "offset": "the simulator's exact contact point in the paddle face frame (mm)"}
    for r in ok:
        cfg = SessionConfig(shots=shots, seed=seed, spike=False, measure_spikes=False, system2=r.system2,
                            controller=ControllerConfig(predictor=r.predictor))
        res = run_session(cfg, executor=executor,
                          progress=None if progress is None else (lambda i, shot, n=r.name: progress(n, shot)))
        offs = np.array([s.run.world.contact.offset_mm for s in res.shots if s.run.world.contact is not None])
        hits = len(offs)
        valid = sum(s.outcome.outcome != "serve_fault" for s in res.shots)
        result[r.name] = contact_errors(offs.reshape(-1, 2), hits, valid)
    return result
