"""`spikepingpong reproduce`: every table of the paper in one command, ours beside theirs.

A run is a list of **cells**, each one measurement: an `eval` of one configuration on one seed (a stroke
policy, a hit predictor, System 2, a scenario, single-target or sequence), a `contact` row on one seed,
the human-player adaptation (`human-model`: record random strokes of player 1, fine-tune the shipped
IMPACT on its first N demonstrations), or the `inference` benchmark. Tables ask for cells; a cell two
tables need (the full system's single-target runs feed `single-target`, `precision-10cm`, `ablation` and
`failures`) runs once. Every finished cell is written atomically to `cells/<key>.json` with its
configuration, the code version and its wall time; `--resume` skips the cells already there (an eval
cell cut short also keeps its finished shots, in `cells/<key>.pending`), so a killed run loses at most
the shots of the cell in progress. The tables are then built from the cells alone: `report.md`,
`results.json` (one key per table, each with `ours` and `paper`) and the plots.

Seeds: every evaluation seed of a preset is disjoint from every seed a shipped model or the human
adaptation was trained on, and from the development seeds (checked before anything runs). Each cell runs
on each seed; a table's figure is the mean and the standard deviation over the seeds (as the paper
reports them; one seed gives no deviation). The paper's figures are those its tables report; where a
cell of theirs is not known (the per-region figures it gives only in its table images, its OOD
positions separately) it is left empty, never guessed.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

TABLES = ("contact", "single-target", "sequence", "ood", "human", "precision-10cm", "ablation", "failures",
          "inference")
CELLS_DIR = "cells"
HUMAN_DATA_SEED = 4300  # the seed of player 1's recorded strokes (a training seed: never an evaluation seed)
HUMAN_FIT_SEED = 0  # the fine-tune's own seed (minibatch order)


class ReproduceError(RuntimeError):
    """A run that cannot start as asked (an output folder in use, overlapping seeds, a missing model)."""


# -- presets -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Preset:
    """How much of everything: seeds (one cell per seed), shots per cell, the human adaptation's size."""

    name: str
    seeds: tuple[int, ...]
    shots: int  # single-target, OOD, human and ablation cells: aimed at A-D in turn
    sequence_shots: int  # the random-target sequence (the paper: 100, 25 per region)
    contact_shots: int
    camera: str  # the camera path of every cell (the camera model renders a vision policy's decision frame)
    human_demos: int  # player 1's demonstrations fine-tuned on (the paper: 100)
    human_epochs: int
    human_max_episodes: int  # recorded at most, in batches, until there are human_demos demonstrations
    inference_shots: int
    inference_repeat: int
    inference_calls: int  # calls of each chunk policy (ACT, DP) timed
    note: str

    def __post_init__(self) -> None:
        if not self.seeds:
            raise ValueError("seeds: expected at least one evaluation seed")
        for k in ("shots", "sequence_shots", "contact_shots", "human_demos", "human_epochs",
                  "human_max_episodes", "inference_shots", "inference_repeat", "inference_calls"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k}: expected at least 1, got {getattr(self, k)}")
        if self.camera not in ("rendered", "model"):
            raise ValueError(f"camera: expected 'rendered' or 'model', got {self.camera!r}")


PRESETS = {
    # one seed, few shots: every table in under 10 minutes on a 2-core machine; not the paper's statistics
    "quick": Preset("quick", seeds=(8700,), shots=32, sequence_shots=32, contact_shots=32,
                    camera="model", human_demos=30, human_epochs=30, human_max_episodes=200, inference_shots=3,
                    inference_repeat=2, inference_calls=8,
                    note="quick preset: one seed per cell and few shots (8 per region); the figures show the shape "
                         "of the tables, not the paper's statistics"),
    # the paper's counts: 100-shot cells (25 per region; its sequence is 100 shots), 100 demonstrations of
    # one player, three seeds per cell
    "paper": Preset("paper", seeds=(8700, 8800, 8900), shots=100, sequence_shots=100,
                    contact_shots=200, camera="model", human_demos=100, human_epochs=60, human_max_episodes=800,
                    inference_shots=6, inference_repeat=20, inference_calls=40,
                    note="paper preset: three seeds per cell, the paper's shot counts (100 per cell, 25 per region; "
                         "200 contacts per seed); mean and standard deviation over the seeds"),
    # the tests' preset: a handful of shots, a tiny fine-tune
    "tiny": Preset("tiny", seeds=(8700,), shots=2, sequence_shots=2, contact_shots=2,
                   camera="model", human_demos=8, human_epochs=2, human_max_episodes=60, inference_shots=1,
                   inference_repeat=1, inference_calls=1,
                   note="tiny preset (tests): a handful of shots per cell; the numbers mean nothing"),
}


# -- the paper's figures -------------------------------------------------------------------------------
# The paper's tables (ICLR 2026, real robot), as fractions (success) or mm. Sources: Table 1 (hit-point
# error, Y = lateral and Z = vertical on the paddle), Table 3 (single target, A-D, 30 / 20 cm: only the
# averages and the full system's 30 cm per region are known to us; the 20 cm figures of the vision
# baselines are the lower ends of the ranges the paper states), Table 4 (the 100-shot sequence), Table 5
# (OOD: both off-centre positions together), Table 6 (human players: fine-tuned on 100 demonstrations of
# one player; 30 cm), Table 7 (ablation, 30 cm), Table 8 (10 cm; Büchler et al.'s HYSR 8 %), Table 9
# (failures: 79.1 % of the full system's failures land in the right quadrant outside the circle) and
# Table 2 (inference, RTX 4090).
PAPER = {
    "contact": {
        "system1": {"mae_mm": 44.13, "rmse_mm": 50.62, "mae_lateral_mm": 53.65, "mae_vertical_mm": 34.62},
        "rnn": {"mae_mm": 22.80, "rmse_mm": 23.73, "mae_lateral_mm": 24.10, "mae_vertical_mm": 21.50},
        "system1+system2": {"mae_mm": 12.34, "rmse_mm": 13.85, "mae_lateral_mm": 9.87, "mae_vertical_mm": 14.82},
    },
    "single-target": {
        "act": {"success_30cm": 0.19, "success_20cm": 0.07},
        "act-vision": {"success_30cm": 0.12, "success_20cm": 0.04},
        "dp": {"success_30cm": 0.06, "success_20cm": 0.02},
        "dp-vision": {"success_30cm": 0.03, "success_20cm": 0.01},
        "full": {"success_30cm": 0.92, "success_20cm": 0.70, "A_30cm": 0.91, "B_30cm": 0.93, "C_30cm": 0.92,
                 "D_30cm": 0.93},
        "human-average": {"success_30cm": 0.53, "success_20cm": 0.33},
    },
    "sequence": {"act": {"success_30cm": 0.15}, "act-vision": {"success_30cm": 0.08}, "dp": {"success_30cm": 0.02},
                 "dp-vision": {"success_30cm": 0.01}, "full": {"success_30cm": 0.78},
                 "human-average": {"success_30cm": 0.45}},
    "ood": {"full (left and right)": {"success_30cm": 0.74, "success_20cm": 0.52}},
    "human": {"fine-tuned, player 1": {"success_30cm": 0.47}, "fine-tuned, player 2 (unseen)": {"success_30cm": 0.31}},
    "precision-10cm": {"full": {"success_10cm": 0.31, "success_10cm_std": 0.03},
                       "HYSR (Büchler et al.)": {"success_10cm": 0.08}},
    "ablation": {"system1+impact": {"single_30cm": 0.23, "sequence_30cm": 0.15},
                 "rnn+impact": {"single_30cm": 0.67, "sequence_30cm": 0.52},
                 "full": {"single_30cm": 0.92, "sequence_30cm": 0.78}},
    "failures": {"outside_circle_of_failures": 0.791},
    "inference": {"impact": {"ms": 0.407}, "act": {"ms": 7.15}, "dp": {"ms": 25.18}},
}


# -- methods -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Method:
    """A configuration evaluated: the stroke policy, the hit predictor and System 2."""

    name: str
    label: str
    policy: str
    predictor: str
    system2: str


METHODS = {m.name: m for m in (
    Method("fixed", "fixed stroke (System 1 + System 2)", "fixed", "system1", "shipped"),
    Method("act", "ACT", "act", "system1", "none"),
    Method("act-vision", "ACT with vision", "act-vision", "system1", "none"),
    Method("dp", "Diffusion Policy", "dp", "system1", "none"),
    Method("dp-vision", "Diffusion Policy with vision", "dp-vision", "system1", "none"),
    Method("full", "IMPACT + System 1 + System 2 (the paper's full system)", "impact", "system1", "shipped"),
    Method("full-hindsight", "ours: IMPACT relabelled in hindsight + System 1 + System 2", "impact-hindsight",
           "system1", "shipped"),
    Method("full-hindsight-ekf", "ours: IMPACT relabelled in hindsight, on an EKF's states + System 1 + System 2",
           "impact-hindsight-ekf", "system1", "shipped"),
    Method("full-planner", "ours: IMPACT taught by the planner, on an EKF's states + System 1 + System 2",
           "impact-planner", "system1", "shipped"),
    Method("planner", "ours: stroke planner + physics predictor", "planner", "physics", "none"),
    Method("system1+impact", "System 1 + IMPACT", "impact", "system1", "none"),
    Method("rnn+impact", "RNN + IMPACT", "impact", "rnn", "none"),
    Method("full-human", "IMPACT fine-tuned on player 1 + System 1 + System 2", "@human-model", "system1", "shipped"),
)}
PLAYERS = {"player 1": "human-steady-test-v1", "player 2 (unseen)": "human-attacker-v1"}
OOD = {"left": "launcher-left-v0", "right": "launcher-right-v0"}
CONTACT_ROWS = (("system1", "system1", "none"), ("rnn", "rnn", "none"), ("system1+system2", "system1", "shipped"),
                ("physics", "physics", "none"), ("physics+system2", "physics", "shipped"))


# -- cells ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Cell:
    """One measurement. `spec` is everything that decides its result (with the code version)."""

    kind: str  # "eval", "contact", "human-model", "inference"
    spec: tuple = field(default_factory=tuple)  # sorted (key, value) pairs

    @staticmethod
    def make(kind: str, **spec) -> Cell:
        return Cell(kind, tuple(sorted(spec.items())))

    @property
    def d(self) -> dict:
        return dict(self.spec)

    @property
    def key(self) -> str:
        d = self.d
        if self.kind == "eval":
            task = "sequence" if d["sequence"] else "single"
            return (f"eval_{d['method']}_{d['scenario']}_{task}_{d['camera']}_{d['shots']}shots_seed{d['seed']}")
        if self.kind == "contact":
            return f"contact_{d['row']}_{d['camera']}_{d['shots']}shots_seed{d['seed']}"
        if self.kind == "human-model":
            return (f"human-model_{d['demos']}demos_{d['epochs']}epochs_{d['max_episodes']}max_{d['scenario']}_"
                    f"seed{d['data_seed']}_{d['camera']}")
        return f"inference_{d['shots']}shots_{d['repeat']}x_{d['calls']}calls"


def _eval_cell(preset: Preset, method: str, seed: int, scenario: str = "launcher-center-v0",
               sequence: bool = False) -> Cell:
    m = METHODS[method]
    extra = {"model": _human_cell(preset).key} if m.policy == "@human-model" else {}  # which fine-tune it scores
    return Cell.make("eval", method=method, policy=m.policy, predictor=m.predictor, system2=m.system2,
                     scenario=scenario, sequence=sequence, shots=preset.sequence_shots if sequence else preset.shots,
                     seed=seed, camera=preset.camera, **extra)


def _human_cell(preset: Preset) -> Cell:
    return Cell.make("human-model", demos=preset.human_demos, epochs=preset.human_epochs,
                     max_episodes=preset.human_max_episodes, camera=preset.camera, data_seed=HUMAN_DATA_SEED,
                     scenario="human-steady-fit-v1")


SINGLE = ("fixed", "act", "act-vision", "dp", "dp-vision", "full", "full-hindsight", "full-hindsight-ekf",
          "full-planner", "planner")
SEQUENCE = ("act", "act-vision", "dp", "dp-vision", "full", "full-hindsight", "full-hindsight-ekf", "full-planner",
            "planner")


def cells_for(table: str, preset: Preset) -> list[Cell]:
    """The cells `table` is built from, in the order they run."""
    seeds = preset.seeds
    if table == "contact":
        return [Cell.make("contact", row=r, predictor=p, system2=s, shots=preset.contact_shots, seed=seed,
                          camera=preset.camera) for r, p, s in CONTACT_ROWS for seed in seeds]
    if table == "single-target":
        return [_eval_cell(preset, m, s) for m in SINGLE for s in seeds]
    if table == "sequence":
        return [_eval_cell(preset, m, s, sequence=True) for m in SEQUENCE for s in seeds]
    if table == "ood":
        return [_eval_cell(preset, m, s, scenario=sc) for m in ("full", "planner") for sc in OOD.values()
                for s in seeds]
    if table == "human":
        evals = [_eval_cell(preset, m, s, scenario=sc) for m in ("full", "full-human", "planner")
                 for sc in PLAYERS.values() for s in seeds]
        return [_human_cell(preset), *evals]
    if table == "precision-10cm":
        return [_eval_cell(preset, m, s) for m in ("full", "planner") for s in seeds]
    if table == "ablation":
        return [_eval_cell(preset, m, s, sequence=q) for m in ("system1+impact", "rnn+impact", "full")
                for q in (False, True) for s in seeds]
    if table == "failures":
        return [_eval_cell(preset, m, s, sequence=q) for m in ("full", "planner") for q in (False, True)
                for s in seeds]
    if table == "inference":
        return [Cell.make("inference", shots=preset.inference_shots, repeat=preset.inference_repeat,
                          calls=preset.inference_calls, seed=preset.seeds[0])]
    raise ValueError(f"unknown table {table!r}; expected one of {', '.join(TABLES)}")


def plan(tables: list[str], preset: Preset) -> list[Cell]:
    """Every cell the tables need, each once, the human model before the cells that use it."""
    out: list[Cell] = []
    for t in tables:
        for c in cells_for(t, preset):
            if c not in out:
                out.append(c)
    return sorted(out, key=lambda c: c.kind != "human-model")  # stable: otherwise in the tables' order


# wall seconds a shot takes on the reference machine (2 cores) with the default two workers (measured: the
# paper preset's eval and contact cells at 57b874b, 0.20-0.24 s a shot; the rendered path from `bench collect`)
SECONDS_PER_SHOT = {"model": 0.22, "rendered": 1.5}


def estimate_s(cells: list[Cell]) -> float:
    """A rough wall time on the reference machine (2 cores) with the default two workers (the paper preset
    at 57b874b: 45 min against 51 estimated; the quick one 6.4 against 7)."""
    total = 0.0
    for c in cells:
        d = c.d
        if c.kind in ("eval", "contact"):
            total += 3.0 + d["shots"] * SECONDS_PER_SHOT[d["camera"]]
        elif c.kind == "human-model":
            # about one random stroke in five lands in a region (measured against player 1)
            total += 10.0 + min(d["max_episodes"], 5 * d["demos"]) * SECONDS_PER_SHOT[d["camera"]] + 0.1 * d["epochs"]
        else:
            total += 30.0 + 0.8 * d["calls"]
    return total


def check_seeds(preset: Preset) -> None:
    """Refuse evaluation seeds a shipped model (or the human adaptation) was trained on, or development chose on."""
    from spikepingpong.runtime.evaluate import overlapping_seeds

    for s in preset.seeds:
        if s == HUMAN_DATA_SEED:
            raise ReproduceError(f"seed {s}: player 1's demonstrations are recorded on it; choose other seeds")
        warn = overlapping_seeds(s)
        if warn:
            raise ReproduceError(f"preset {preset.name!r}: {warn[0]}")


# -- running a cell ------------------------------------------------------------------------------------
def cell_path(out: Path, cell: Cell) -> Path:
    return out / CELLS_DIR / f"{cell.key}.json"


def load_cell(out: Path, cell: Cell) -> dict | None:
    """The finished cell's record, or None (absent, unreadable or another configuration)."""
    p = cell_path(out, cell)
    if not p.is_file():
        return None
    try:
        rec = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if rec.get("kind") != cell.kind or rec.get("spec") != _spec_json(cell):
        return None
    return None if "not_run" in (rec.get("result") or {}) else rec  # an older run's "not run": try it again


def _spec_json(cell: Cell) -> dict:
    return json.loads(json.dumps(cell.d))


def _compact_shots(rows: list[dict]) -> list[list]:
    """Each shot as [target, outcome, landing x, landing y, distance to target] (None where it has none)."""
    out = []
    for r in rows:
        xy = r["truth"]["landing_xy_m"]
        out.append([r["target"], r["outcome"], None if xy is None else round(float(xy[0]), 4),
                    None if xy is None else round(float(xy[1]), 4),
                    None if (dist := r["truth"]["distance_to_target_m"]) is None else round(dist, 4)])
    return out


def _run_eval(cell: Cell, out: Path, executor, resume: bool, progress) -> dict:
    from spikepingpong.runtime.evaluate import EvalConfig, evaluate
    from spikepingpong.runtime.parallel import PendingMismatch

    d = cell.d
    policy = d["policy"]
    if policy == "@human-model":
        policy = str(human_model_path(out, d["model"]))
        if not Path(policy).is_file():
            raise ReproduceError(f"{policy}: the fine-tuned model is missing (its human-model cell has not "
                                 "finished)")
    cfg = EvalConfig(policy=policy, predictor=d["predictor"], system2=d["system2"], scenario=d["scenario"],
                     shots=d["shots"], seed=d["seed"], sequence=d["sequence"], camera=d["camera"], spike=False)
    pending = cell_path(out, cell).with_suffix(".pending")
    again = resume and pending.exists()
    try:
        s = evaluate(cfg, progress=progress, executor=executor, pending=pending, resume=again)
    except PendingMismatch:  # another code version's (or configuration's) shots: this cell starts again
        if not again:
            raise
        shutil.rmtree(pending, ignore_errors=True)
        s = evaluate(cfg, progress=progress, executor=executor, pending=pending, resume=False)
    keys = ("shots", "valid_shots", "hit_rate", "return_rate", "success_30cm", "success_20cm", "success_10cm",
            "contact_mae_mm", "failures", "landing_distance_m", "warnings")
    result = {k: s.get(k) for k in keys}
    result["by_target"] = {t: {k: m.get(k) for k in ("valid_shots", "success_30cm", "success_20cm", "success_10cm")}
                           for t, m in s["by_target"].items()}
    result["per_shot"] = _compact_shots(s["per_shot"])
    return result


def _run_contact(cell: Cell, executor, progress) -> dict:
    from spikepingpong.runtime.contact_eval import Row as ContactRow
    from spikepingpong.runtime.contact_eval import available, contact_errors
    from spikepingpong.runtime.controller import ControllerConfig
    from spikepingpong.runtime.session import SessionConfig, run_session

    d = cell.d
    ok, missing = available((ContactRow(d["row"], d["predictor"], d["system2"]),))
    if not ok:
        return {"not_run": missing[d["row"]]}
    cfg = SessionConfig(shots=d["shots"], seed=d["seed"], spike=False, measure_spikes=False, system2=d["system2"],
                        camera=d["camera"], controller=ControllerConfig(predictor=d["predictor"]))
    res = run_session(cfg, executor=executor, progress=progress)
    offs = np.array([s.run.world.contact.offset_mm for s in res.shots
                     if s.run.world.contact is not None]).reshape(-1, 2)
    valid = sum(s.outcome.outcome != "serve_fault" for s in res.shots)
    out = contact_errors(offs, len(offs), valid)
    out["offsets_mm"] = np.round(offs, 2).tolist()
    return out


def human_model_path(out: Path, key: str) -> Path:
    """The fine-tuned model of the human-model cell `key` (one file per cell: never another's)."""
    return out / "models" / f"impact_{key}.npz"


def _run_human_model(cell: Cell, out: Path, executor, progress_text: Callable[[str], None]) -> dict:
    """Record random strokes of player 1 (the even-id half of its states) in batches until there are
    `demos` demonstrations, then fine-tune the shipped IMPACT on the first `demos` of them."""
    from spikepingpong.perception.impact import SHIPPED
    from spikepingpong.runtime.controller import ControllerConfig
    from spikepingpong.runtime.session import SessionConfig, make_recorder, run_session
    from spikepingpong.training.impact import extract, fit_and_save

    d = cell.d
    if not SHIPPED["onehot"].is_file():
        raise ReproduceError("no shipped IMPACT model to fine-tune (train one with 'spikepingpong train impact')")
    root = out / "human" / cell.key
    shutil.rmtree(root, ignore_errors=True)  # a cut-short recording: this cell starts again
    root.parent.mkdir(parents=True, exist_ok=True)
    recorded, demos, batch = 0, 0, max(8, min(50, d["demos"] * 3))
    while demos < d["demos"] and recorded < d["max_episodes"]:
        n = min(batch, d["max_episodes"] - recorded)
        rec = make_recorder(root, d["scenario"], d["data_seed"], "system1", "none", "random", camera=d["camera"])
        cfg = SessionConfig(shots=n, seed=d["data_seed"], scenario=d["scenario"], spike=False, measure_spikes=False,
                            stroke="random", first=recorded, camera=d["camera"],
                            controller=ControllerConfig(predictor="system1"))
        run_session(cfg, recorder=rec, executor=executor)
        recorded += n
        try:
            demos = len(extract(root, "random")[0])
        except ValueError:  # none yet
            demos = 0
        progress_text(f"player 1: {recorded} strokes recorded, {demos} demonstrations")
    if demos < d["demos"]:
        raise ReproduceError(f"player 1: {demos} demonstrations in {recorded} strokes, fewer than the {d['demos']} "
                             "asked for (raise the preset's human_max_episodes)")
    path = human_model_path(out, cell.key)
    path.parent.mkdir(parents=True, exist_ok=True)
    res = fit_and_save(root, path, init=SHIPPED["onehot"], epochs=d["epochs"], seed=HUMAN_FIT_SEED,
                       max_demos=d["demos"], batch=4)
    card = res["card"]
    return {"model": str(path.relative_to(out)), "episodes": recorded, "demonstrations": d["demos"],
            "split": card["split"]["counts"], "figures": card.get("figures"), "best_epoch": card.get("best_epoch"),
            "by_region": card.get("by_region")}


def _run_inference(cell: Cell) -> dict:
    from spikepingpong.bench.policies import run

    d = cell.d
    r = run(shots=d["shots"], seed=d["seed"], repeat=d["repeat"], chunk_calls=d["calls"])
    return {k: v for k, v in r.items() if k not in ("paper_ms", "targets")}


def run_cell(cell: Cell, out: Path, executor=None, resume: bool = False, progress=None,
             progress_text: Callable[[str], None] | None = None) -> dict:
    """Run one cell and write its record atomically; the record."""
    from spikepingpong.atomic import json_safe
    from spikepingpong.runtime.runs import atomic_write_json
    from spikepingpong.version import code_version

    version = code_version()  # before it runs: the code that ran it (a commit made meanwhile is not)
    t0 = time.perf_counter()
    if cell.kind == "eval":
        result = _run_eval(cell, out, executor, resume, progress)
    elif cell.kind == "contact":
        result = _run_contact(cell, executor, progress)
    elif cell.kind == "human-model":
        result = _run_human_model(cell, out, executor, progress_text or (lambda s: None))
    elif cell.kind == "inference":
        result = _run_inference(cell)
    else:
        raise ValueError(f"unknown cell kind {cell.kind!r}")
    rec = {"kind": cell.kind, "spec": _spec_json(cell), "key": cell.key, "code_version": version,
           "wall_s": time.perf_counter() - t0, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "result": result}
    if "not_run" in result:  # not a measurement: nothing is kept, a later run tries again
        return rec
    path = cell_path(out, cell)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, json_safe(rec))
    return rec


# -- the run -------------------------------------------------------------------------------------------
RUN_FILE = "reproduce.json"


def unavailable(tables: list[str]) -> dict[str, str]:
    """{table: why it cannot run here} (the human table needs the real DeepMind ball states)."""
    from spikepingpong.sim.human import default_data_dir

    why: dict[str, str] = {}
    if "human" in tables:
        from spikepingpong.sim.human import HumanShots

        path = default_data_dir() / "deepmind_ball_states" / "rallies.json"
        if not path.is_file():
            why["human"] = (f"the real DeepMind ball states are not at {path} (the human players' shots): put the "
                            "shared data beside the checkout or point SPIKEPINGPONG_DATA at it, then --resume")
        else:
            try:
                for player in ("steady-fit", "steady-test", "attacker"):
                    HumanShots.from_file(path, player)
            except (OSError, ValueError) as exc:
                why["human"] = f"the human players' shots cannot be read: {exc}"
    return why


def prepare(out: Path, tables: list[str], preset: Preset, resume: bool) -> list[Cell]:
    """Check the output folder and the seeds; the cells to run (all, or with resume those not finished)."""
    check_seeds(preset)
    out.mkdir(parents=True, exist_ok=True)
    run_file = out / RUN_FILE
    if run_file.exists():
        try:
            old = json.loads(run_file.read_text())
        except (OSError, json.JSONDecodeError):
            old = {}
        if not resume:
            raise ReproduceError(f"{out}: holds a reproduce run ({old.get('preset', '?')} preset); add --resume "
                                 "to finish or extend it, or choose another --out")
        if old.get("preset") not in (None, preset.name):
            raise ReproduceError(f"{out}: holds a run of the {old.get('preset')!r} preset, not {preset.name!r}; "
                                 "choose another --out")
    elif resume:
        raise ReproduceError(f"{out}: nothing to resume (no {RUN_FILE} there)")
    elif any(p.name != ".reproduce.lock" for p in out.iterdir()):
        raise ReproduceError(f"{out}: not empty; reproduce writes into a new or empty folder")
    skip = unavailable(tables)
    cells = plan([t for t in tables if t not in skip], preset)
    return [c for c in cells if not (resume and load_cell(out, c) is not None)]


def write_run_file(out: Path, preset: Preset, tables: list[str]) -> None:
    from spikepingpong.runtime.runs import atomic_write_json

    old: dict = {}
    if (out / RUN_FILE).exists():
        try:
            old = json.loads((out / RUN_FILE).read_text())
        except (OSError, json.JSONDecodeError):
            old = {}
    asked = list(dict.fromkeys([*old.get("tables", []), *tables]))
    atomic_write_json(out / RUN_FILE, {"preset": preset.name, "tables": [t for t in TABLES if t in asked],
                                       "preset_config": asdict(preset), "unavailable": unavailable(asked)})


def run_all(out: Path, tables: list[str], preset: Preset, executor=None, resume: bool = False,
            on_cell: Callable[[Cell, int, int], object] | None = None, shot_bar=None,
            progress_text: Callable[[str], None] | None = None,
            on_failure: Callable[[Cell, str], object] | None = None) -> dict:
    """Run the cells the tables need (skipping finished ones with resume), then write the report; the
    results (results.json's content, with `failed_cells`: {key: why} for the cells that could not run).
    on_cell(cell, i, n) before each cell; shot_bar(cell) a context manager yielding tick(shot), called after
    each of its shots; on_failure(cell, why) when a cell cannot run (the others go on)."""
    from contextlib import nullcontext

    from spikepingpong.runtime.reproduce_report import write_report

    with locked(out):
        todo = prepare(out, tables, preset, resume)
        write_run_file(out, preset, tables)
        failed: dict[str, str] = {}
        for i, cell in enumerate(todo):
            if on_cell is not None:
                on_cell(cell, i, len(todo))
            with (shot_bar(cell) if shot_bar is not None else nullcontext(None)) as tick:
                error = try_cell(cell, out, executor=executor, resume=resume,
                                 progress=None if tick is None else (lambda i, shot, tick=tick: tick(shot)),
                                 progress_text=progress_text)
            if error is not None:
                failed[cell.key] = error
                if on_failure is not None:
                    on_failure(cell, error)
        results = write_report(out)
    results["failed_cells"] = failed
    return results


# errors of one cell that leave the others to run (a missing or mismatched model, too few demonstrations);
# anything else (a crash, an interrupt) stops the run, and --resume goes on from there
CELL_ERRORS = (ValueError, ReproduceError, FileNotFoundError)


def try_cell(cell: Cell, out: Path, **kw) -> str | None:
    """run_cell; None when the cell finished, else why it could not (the run carries on without it)."""
    try:
        rec = run_cell(cell, out, **kw)
    except CELL_ERRORS as exc:
        return f"{type(exc).__name__}: {exc}"
    return rec["result"].get("not_run")


def locked(out: Path):
    """An exclusive lock on the output folder for the whole run: two runs never write one folder at once."""
    from contextlib import contextmanager

    @contextmanager
    def hold():
        from spikepingpong.runtime.parallel import ParallelError

        out.mkdir(parents=True, exist_ok=True)
        fh = open(out / ".reproduce.lock", "a+")  # noqa: SIM115 - held for the run
        try:
            try:
                import fcntl

                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except ImportError:  # pragma: no cover - not POSIX
                pass
            except OSError:
                raise ReproduceError(f"{out}: another reproduce run is writing here now") from None
            yield
        except ParallelError as exc:
            raise ReproduceError(str(exc)) from None
        finally:
            fh.close()

    return hold()
