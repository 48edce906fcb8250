"""The tables of `spikepingpong reproduce`, built from its finished cells alone: `results.json` (one key per
table, each with `ours` and `paper`), `report.md` (every table in the paper's layout, ours beside theirs,
with the set-up, the seeds, the code versions and the time each table took) and the plots (success by
region and method, the landings of each method, the contact offsets of each hit predictor).

A figure of ours is the mean over the preset's seeds with the standard deviation (`mean ± sd`; one seed
gives none); a cell that has not run (yet) shows `not run`. A paper figure we do not know is `-`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.runtime import reproduce as R

SETUP = ("Simulation, not the paper's robot: the ball flies with drag, Magnus lift, spin decay and bounce friction "
         "under physics randomised per shot around the identified set; the IRB 120 has its joint limits and servo "
         "lag; System 1 sees 60 Hz RGB-D frames through the ArUco-calibrated camera; every decision acts only "
         "after its compute time. Launcher shots unless a table says otherwise.")
CAMERAS = {"rendered": "rendered frames through the ball detector",
           "model": "the camera model fitted on the rendered pipeline (the detector's measurements without "
                    "rendering; a vision policy's decision frame is rendered on demand)"}


# -- reading the cells ---------------------------------------------------------------------------------
def _run_info(out: Path) -> tuple[R.Preset, list[str], dict[str, str]]:
    rec = json.loads((out / R.RUN_FILE).read_text())
    from dataclasses import fields

    known = {f.name for f in fields(R.Preset)}
    cfg = {k: v for k, v in rec["preset_config"].items() if k in known}
    preset = R.Preset(**{**cfg, "seeds": tuple(cfg["seeds"])})
    return preset, list(rec["tables"]), dict(rec.get("unavailable", {}))


class Cells:
    """The finished cells of a run folder, by cell."""

    def __init__(self, out: Path):
        self.out = out
        self.records: dict[R.Cell, dict] = {}

    def get(self, cell: R.Cell) -> dict | None:
        if cell not in self.records:
            rec = R.load_cell(self.out, cell)
            if rec is None:
                return None
            self.records[cell] = rec
        return self.records[cell]


def _stat(values: list[float | None]) -> dict | None:
    v = [float(x) for x in values if x is not None]
    if not v:
        return None
    return {"mean": float(np.mean(v)), "sd": float(np.std(v, ddof=1)) if len(v) > 1 else None, "n_seeds": len(v),
            "values": v}


def _over_seeds(cells: Cells, preset: R.Preset, make, pick) -> dict | None:
    """pick(result) on the cell of each seed (make(seed) -> Cell), as mean ± sd; None if no seed's cell has
    finished; a mean of None where they finished with nothing to measure (a region no shot aimed at)."""
    vals, ran = [], 0
    for s in preset.seeds:
        rec = cells.get(make(s))
        if rec is not None and "not_run" not in rec["result"]:
            ran += 1
            vals.append(pick(rec["result"]))
    if not ran:
        return None
    return _stat(vals) or {"mean": None, "sd": None, "n_seeds": 0, "values": []}


def _rate(key: str):
    return lambda r: r.get(key)


def _region(t: str, key: str):
    return lambda r: r["by_target"].get(t, {}).get(key)


def _eval_row(cells: Cells, preset: R.Preset, method: str, columns: dict, scenario: str = "launcher-center-v0",
              sequence: bool = False) -> dict:
    return {c: _over_seeds(cells, preset, lambda s: R._eval_cell(preset, method, s, scenario, sequence), f)
            for c, f in columns.items()}


REGION_COLUMNS = {**{f"{t}_30cm": _region(t, "success_30cm") for t in C.TARGET_NAMES},
                  "success_30cm": _rate("success_30cm"), "success_20cm": _rate("success_20cm")}


# -- the tables ----------------------------------------------------------------------------------------
def table_contact(cells: Cells, preset: R.Preset) -> dict:
    cols = ("mae_mm", "rmse_mm", "mae_lateral_mm", "mae_vertical_mm", "hit_rate")
    rows = []
    for name, pred, s2 in R.CONTACT_ROWS:
        ours = {c: _over_seeds(cells, preset, lambda s, n=name, p=pred, q=s2: R.Cell.make(
            "contact", row=n, predictor=p, system2=q, shots=preset.contact_shots, seed=s, camera=preset.camera),
            lambda r, c=c: r.get(c)) for c in cols}
        label = {"system1": "System 1 only", "rnn": "RNN-based", "system1+system2": "System 1 + System 2",
                 "physics": "ours: EKF + physics predictor", "physics+system2": "ours: EKF + physics + System 2"}[name]
        rows.append({"key": name, "label": label, "ours": ours, "paper": R.PAPER["contact"].get(name, {})})
    return {"title": "Hit-point prediction error (mm, contact offset on the paddle)", "columns": list(cols),
            "units": {"hit_rate": "%"}, "rows": rows,
            "notes": ["lateral / vertical are the paper's Y / Z axes on the paddle face; the offset is the "
                      "simulator's exact contact point (the spike camera measures it to about 0.5 mm)"]}


def _method_rows(cells, preset, methods, columns, paper_table, sequence=False) -> list[dict]:
    return [{"key": m, "label": R.METHODS[m].label, "ours": _eval_row(cells, preset, m, columns, sequence=sequence),
             "paper": R.PAPER[paper_table].get(m, {})} for m in methods]


def table_single(cells: Cells, preset: R.Preset) -> dict:
    rows = _method_rows(cells, preset, R.SINGLE, REGION_COLUMNS, "single-target")
    rows.append({"key": "human-average", "label": "human average (the paper's players)", "ours": {},
                 "paper": R.PAPER["single-target"]["human-average"]})
    return {"title": "Single target: success within 30 cm per region A-D, and within 30 / 20 cm over all",
            "columns": list(REGION_COLUMNS), "units": "%", "rows": rows,
            "notes": ["the paper gives per-region figures only for its full system; the 20 cm figures of its vision "
                      "baselines are the lower ends of the ranges it states"]}


def table_sequence(cells: Cells, preset: R.Preset) -> dict:
    rows = _method_rows(cells, preset, R.SEQUENCE, REGION_COLUMNS, "sequence", sequence=True)
    rows.append({"key": "human-average", "label": "human average (the paper's players)", "ours": {},
                 "paper": R.PAPER["sequence"]["human-average"]})
    return {"title": f"Random-target sequence ({preset.sequence_shots} shots, the targets in a seeded random "
                     "order, 25 of each region in every 100)", "columns": list(REGION_COLUMNS), "units": "%",
            "rows": rows, "notes": []}


def table_ood(cells: Cells, preset: R.Preset) -> dict:
    cols = {"success_30cm": _rate("success_30cm"), "success_20cm": _rate("success_20cm")}
    rows = []
    for m in ("full", "planner"):
        for side, sc in R.OOD.items():
            rows.append({"key": f"{m}/{side}", "label": f"{R.METHODS[m].label}, launcher 0.5 m {side}",
                         "ours": _eval_row(cells, preset, m, cols, scenario=sc), "paper": {}})
        both = {c: _both_sides(cells, preset, m, f) for c, f in cols.items()}
        rows.append({"key": f"{m}/both", "label": f"{R.METHODS[m].label}, both positions",
                     "ours": both, "paper": R.PAPER["ood"]["full (left and right)"] if m == "full" else {}})
    return {"title": "Out of distribution: the launcher 0.5 m off centre (never trained on)", "columns": list(cols),
            "units": "%", "rows": rows,
            "notes": ["the paper reports both off-centre positions together; its models were trained at the centre, "
                      "as ours were"]}


def _both_sides(cells: Cells, preset: R.Preset, method: str, pick) -> dict | None:
    """The two off-centre positions together: per seed the mean of the sides, then mean ± sd over seeds."""
    per_seed = []
    for s in preset.seeds:
        recs = [cells.get(R._eval_cell(preset, method, s, sc)) for sc in R.OOD.values()]
        vals = [pick(r["result"]) for r in recs if r is not None]
        if len(vals) == len(R.OOD) and all(v is not None for v in vals):
            per_seed.append(float(np.mean(vals)))
    return _stat(per_seed)


def table_human(cells: Cells, preset: R.Preset) -> dict:
    cols = {"success_30cm": _rate("success_30cm"), "success_20cm": _rate("success_20cm")}
    rows = []
    for m, what in (("full", "IMPACT as shipped, the paper's labels (launcher-trained)"),
                    ("full-human", "IMPACT fine-tuned on player 1"), ("planner", R.METHODS["planner"].label)):
        for player, sc in R.PLAYERS.items():
            paper = {}
            if m == "full-human":
                paper = R.PAPER["human"]["fine-tuned, player 1" if player == "player 1"
                                         else "fine-tuned, player 2 (unseen)"]
            rows.append({"key": f"{m}/{player}", "label": f"{what}, against {player}",
                         "ours": _eval_row(cells, preset, m, cols, scenario=sc), "paper": paper})
    model = cells.get(R._human_cell(preset))
    notes = [f"players: real DeepMind rally balls whose flight under our physics reaches the arm's workspace, split "
             f"at their median speed: player 1 (steady, {_players()['steady']} states; fine-tuned on the even-id half, "
             f"{_players()['steady-fit']}, tested on the odd-id half, {_players()['steady-test']}) and player 2 "
             f"(attacker, {_players()['attacker']} states, never trained on)"]
    if model is not None:
        r = model["result"]
        sp = r["split"]
        notes.append(f"fine-tune: the shipped IMPACT on player 1's first {r['demonstrations']} demonstrations (of "
                     f"{r['episodes']} random strokes, seed {R.HUMAN_DATA_SEED}), split by episode: trained on "
                     f"{sp.get('train')}, the epoch chosen on {sp.get('val')}, {sp.get('test')} held back; its "
                     "normalisers kept")
    return {"title": "Human players: adapting IMPACT to one player, tested on it and on another",
            "columns": list(cols), "units": "%", "rows": rows, "notes": notes}


def _players() -> dict:
    from spikepingpong.sim.human import HumanShots

    try:
        return {p: len(HumanShots.from_file(player=p)) for p in ("steady", "steady-fit", "steady-test", "attacker")}
    except (OSError, ValueError):
        return {p: "?" for p in ("steady", "steady-fit", "steady-test", "attacker")}


def table_precision(cells: Cells, preset: R.Preset) -> dict:
    cols = {"success_10cm": _rate("success_10cm")}
    rows = _method_rows(cells, preset, ("full", "planner"), cols, "precision-10cm")
    rows.append({"key": "hysr", "label": "HYSR (Büchler et al.), as the paper cites it", "ours": {},
                 "paper": R.PAPER["precision-10cm"]["HYSR (Büchler et al.)"]})
    return {"title": "Precision: success within 10 cm (single target)", "columns": list(cols), "units": "%",
            "rows": rows, "notes": ["the paper's 31 ± 3 % is its full system's"]}


def table_ablation(cells: Cells, preset: R.Preset) -> dict:
    rows = []
    for m in ("system1+impact", "rnn+impact", "full"):
        ours = {"single_30cm": _over_seeds(cells, preset, lambda s, m=m: R._eval_cell(preset, m, s),
                                           _rate("success_30cm")),
                "sequence_30cm": _over_seeds(cells, preset, lambda s, m=m: R._eval_cell(preset, m, s, sequence=True),
                                             _rate("success_30cm"))}
        rows.append({"key": m, "label": R.METHODS[m].label, "ours": ours, "paper": R.PAPER["ablation"][m]})
    return {"title": "Ablation: the hit predictor under IMPACT (success within 30 cm)",
            "columns": ["single_30cm", "sequence_30cm"], "units": "%", "rows": rows, "notes": []}


def table_failures(cells: Cells, preset: R.Preset) -> dict:
    from spikepingpong.eval.metrics import FAILURES

    rows = []
    for m in ("full", "planner"):
        counts = {f: 0 for f in FAILURES}
        shots = 0
        for s in preset.seeds:
            for q in (False, True):
                rec = cells.get(R._eval_cell(preset, m, s, sequence=q))
                if rec is not None:
                    shots += rec["result"]["valid_shots"] or 0
                    for f in FAILURES:
                        counts[f] += rec["result"]["failures"].get(f, 0)
        failed = sum(counts.values())
        ours = {f: ({"mean": counts[f] / failed if failed else 0.0, "sd": None, "count": counts[f]}
                    if shots else None) for f in FAILURES}
        ours["failed_of_shots"] = {"mean": failed / shots, "sd": None, "count": failed} if shots else None
        paper = {"outside_circle": R.PAPER["failures"]["outside_circle_of_failures"]} if m == "full" else {}
        rows.append({"key": m, "label": R.METHODS[m].label, "ours": ours, "paper": paper})
    return {"title": "Failures: each kind's share of the failed shots (single target and sequence together)",
            "columns": [*FAILURES, "failed_of_shots"], "units": "%", "rows": rows,
            "notes": ["outside_circle: in the right quadrant, beyond 30 cm (the paper: 79.1 % of its failures); "
                      "wrong_quadrant: on the opponent's half in another region"]}


def table_inference(cells: Cells, preset: R.Preset) -> dict:
    rec = cells.get(R.cells_for("inference", preset)[0])
    rows = []
    names = {"impact": "IMPACT", "planner": "stroke planner", "system2": "System 2", "rnn": "RNN hit predictor",
             "act": "ACT (literature size)", "dp": "Diffusion Policy (literature size, DDIM 10)",
             "act_shipped": "ACT (shipped)", "dp_shipped": "Diffusion Policy (shipped)",
             "act_vision_shipped": "ACT with vision (shipped)",
             "dp_vision_shipped": "Diffusion Policy with vision (shipped)"}
    r = rec["result"] if rec is not None else {}
    for k, label in names.items():
        d = r.get(k)
        ours = {} if d is None else {c: {"mean": d.get(c), "sd": None, "n_seeds": 1}
                                     for c in ("p50_ms", "p99_ms", "ratio_to_impact")}
        paper = R.PAPER["inference"].get(k, {})
        ref = R.PAPER["inference"]["impact"]["ms"]
        rows.append({"key": k, "label": label, "ours": ours,
                     "paper": {"p50_ms": paper["ms"], "ratio_to_impact": paper["ms"] / ref} if paper else {}})
    return {"title": "Inference per decision (ms, batch 1, one CPU core; the paper: RTX 4090)",
            "columns": ["p50_ms", "p99_ms", "ratio_to_impact"],
            "units": {"p50_ms": "ms", "p99_ms": "ms", "ratio_to_impact": "x"}, "rows": rows,
            "notes": ["the paper's figure is its mean on a GPU; ours the median and p99 on one core of this machine",
                      "timed in the run, beside the other cells' shots on the other workers: `spikepingpong bench "
                      "policies` on an idle machine is the reference figure"]}


BUILDERS = {"contact": table_contact, "single-target": table_single, "sequence": table_sequence, "ood": table_ood,
            "human": table_human, "precision-10cm": table_precision, "ablation": table_ablation,
            "failures": table_failures, "inference": table_inference}


# -- writing -------------------------------------------------------------------------------------------
def _unit(table: dict, col: str) -> str:
    u = table.get("units")
    if isinstance(u, dict):
        return u.get(col, "")
    return u or ""


def _ms(v: float) -> str:
    """A time in ms: three decimals below 1 ms (the decisions of a tenth of a millisecond), one above."""
    return f"{v:.3f}" if abs(v) < 1 else f"{v:.1f}"


def _fmt(v, unit: str) -> str:
    if v is None:
        return "-"
    if unit == "ms":
        if isinstance(v, dict):
            return "n/a" if v.get("mean") is None else _ms(v["mean"]) + (
                "" if v.get("sd") is None else f" ± {_ms(v['sd'])}")
        return _ms(v)
    scale, suffix = (100.0, " %") if unit == "%" else (1.0, " x" if unit == "x" else "")
    if isinstance(v, dict):
        if v.get("mean") is None:
            return "n/a"
        m = v["mean"] * scale
        s = "" if v.get("sd") is None else f" ± {v['sd'] * scale:.1f}"
        return f"{m:.1f}{s}{suffix}" if unit != "x" else f"{m:.0f}{suffix}"
    return f"{v * scale:.1f}{suffix}" if unit != "x" else f"{v:.0f}{suffix}"


def table_markdown(table: dict) -> str:
    cols = table["columns"]
    head = "| method | " + " | ".join(f"{c} (ours / paper)" for c in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 1)]
    for row in table["rows"]:
        cells = []
        for c in cols:
            unit = _unit(table, c)
            ours = row["ours"].get(c) if row["ours"] else None
            ours_s = "not run" if (row["ours"] and ours is None) else ("" if not row["ours"] else _fmt(ours, unit))
            paper = row["paper"].get(c)
            cells.append(f"{ours_s or '·'} / {_fmt(paper, unit)}")
        lines.append(f"| {row['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _json_table(table: dict) -> dict:
    ours = {r["key"]: r["ours"] for r in table["rows"] if r["ours"]}
    paper = {r["key"]: r["paper"] for r in table["rows"] if r["paper"]}
    return {"title": table["title"], "columns": table["columns"], "units": table.get("units", "%"), "ours": ours,
            "paper": paper, "labels": {r["key"]: r["label"] for r in table["rows"]}, "notes": table["notes"]}


def json_table_markdown(info: dict) -> str:
    """A table of results.json (`results["tables"][name]`) as markdown, ours beside the paper's."""
    rows = [{"label": info["labels"][k], "ours": info["ours"].get(k, {}), "paper": info["paper"].get(k, {})}
            for k in info["labels"]]
    return table_markdown({"columns": info["columns"], "rows": rows, "units": info.get("units", "%")})


def _cells_of(table: str, preset: R.Preset, cells: Cells) -> tuple[float, set[str], int, int]:
    wall, versions, done, total = 0.0, set(), 0, 0
    for c in R.cells_for(table, preset):
        total += 1
        rec = cells.get(c)
        if rec is not None:
            done += 1
            wall += rec["wall_s"]
            versions.add(rec["code_version"])
    return wall, versions, done, total


def write_report(out: Path) -> dict:
    """results.json, report.md and the plots from the finished cells in `out`; results.json's content."""
    from spikepingpong.atomic import json_safe
    from spikepingpong.runtime.runs import atomic_write_bytes, atomic_write_json
    from spikepingpong.version import code_version

    out = Path(out)
    preset, tables, missing = _run_info(out)
    cells = Cells(out)
    built = {t: BUILDERS[t](cells, preset) for t in tables}
    for t, why in missing.items():
        if t in built:
            built[t]["notes"].insert(0, f"not run here: {why}")
    setup = f"{SETUP} Camera path: `{preset.camera}`, {CAMERAS[preset.camera]}."
    results: dict = {"preset": preset.name, "preset_note": preset.note, "seeds": list(preset.seeds),
                     "report_code_version": code_version(), "setup": setup, "tables": {}}
    for t, table in built.items():
        wall, versions, done, total = _cells_of(t, preset, cells)
        results["tables"][t] = {**_json_table(table), "wall_s": wall, "code_versions": sorted(versions),
                                "cells_done": done, "cells": total}
    results.update({t: {"ours": v["ours"], "paper": v["paper"]} for t, v in results["tables"].items()})
    files = _plots(out, built, cells, preset)
    results["files"] = ["report.md", "results.json", *files]
    atomic_write_json(out / "results.json", json_safe(results))
    atomic_write_bytes(out / "report.md", report_markdown(results, built).encode())
    return results


def report_markdown(results: dict, built: dict) -> str:
    versions = sorted({v for t in results["tables"].values() for v in t["code_versions"]})
    lines = ["# SpikePingpong: the paper's tables, reproduced", "",
             f"Preset **{results['preset']}**: {results['preset_note']}.", "",
             f"Evaluation seeds: {', '.join(map(str, results['seeds']))} (each cell runs on each; disjoint from "
             "every training and development seed). Figures: ours as mean ± sd over the seeds, then the paper's "
             "(`-`: not reported or not known to us; `not run`: the cell has not finished; `n/a`: no shot to "
             "measure, such as a region no shot of a short sequence aimed at).", "",
             f"Code version of the cells: {', '.join(versions) or '-'}"
             + (" (**mixed**: its cells were run by different code versions)" if len(versions) > 1 else "") + ".", "",
             "**Set-up.** " + results["setup"], ""]
    for t, table in built.items():
        info = results["tables"][t]
        lines += [f"## {t}: {table['title']}", "", table_markdown(table), ""]
        for n in table["notes"]:
            lines.append(f"- {n}")
        lines.append(f"- cells: {info['cells_done']} of {info['cells']} finished, {info['wall_s'] / 60:.1f} min "
                     "of compute (a cell shared with another table is counted in each)")
        lines.append("")
    plots = [f for f in results["files"] if f.endswith(".png")]
    if plots:
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    lines += ["Produced by `spikepingpong reproduce --preset " + results["preset"] + "`.", ""]
    return "\n".join(lines)


def _plots(out: Path, built: dict, cells: Cells, preset: R.Preset) -> list[str]:
    from spikepingpong.runtime.plots import TARGET_COLOURS, _pyplot
    from spikepingpong.runtime.runs import atomic_save_figure

    plt = _pyplot()
    files: list[str] = []
    if "single-target" in built:
        rows = [r for r in built["single-target"]["rows"] if r["ours"]]
        fig, ax = plt.subplots(figsize=(9, 4))
        w = 0.8 / 4
        for j, t in enumerate(C.TARGET_NAMES):
            vals = [((r["ours"].get(f"{t}_30cm") or {}).get("mean") or 0.0) * 100 for r in rows]
            ax.bar(np.arange(len(rows)) + (j - 1.5) * w, vals, w, label=t, color=TARGET_COLOURS[t])
        for i, r in enumerate(rows):
            p = r["paper"].get("success_30cm")
            if p is not None:
                ax.plot([i - 0.4, i + 0.4], [100 * p] * 2, "k--", lw=1)
        ax.set_xticks(np.arange(len(rows)), [r["key"] for r in rows], rotation=20)
        ax.set(ylabel="success within 30 cm (%)", ylim=(0, 100),
               title="single target, by region (dashed: the paper's overall figure)")
        ax.legend(ncols=4, fontsize=8)
        fig.tight_layout()
        atomic_save_figure(fig, out / "success_by_region.png")
        plt.close(fig)
        files.append("success_by_region.png")
        files.append(_landing_plot(out, cells, preset, plt, atomic_save_figure))
    if "contact" in built:
        fig, axes = plt.subplots(1, len(R.CONTACT_ROWS), figsize=(3.2 * len(R.CONTACT_ROWS), 3.4), sharex=True,
                                 sharey=True)
        for ax, (name, pred, s2) in zip(np.atleast_1d(axes), R.CONTACT_ROWS, strict=True):
            pts = []
            for s in preset.seeds:
                rec = cells.get(R.Cell.make("contact", row=name, predictor=pred, system2=s2,
                                            shots=preset.contact_shots, seed=s, camera=preset.camera))
                if rec is not None:
                    pts += rec["result"].get("offsets_mm", [])
            a = np.asarray(pts, float).reshape(-1, 2)
            ax.add_patch(plt.Circle((0, 0), 1000 * C.PADDLE_RADIUS, fill=False, color="0.5"))
            ax.scatter(a[:, 0], a[:, 1], s=6)
            ax.set(title=name, xlabel="lateral (mm)", aspect="equal", xlim=(-90, 90), ylim=(-90, 90))
        np.atleast_1d(axes)[0].set_ylabel("vertical (mm)")
        fig.suptitle("contact offsets on the paddle face, per hit predictor")
        fig.tight_layout()
        atomic_save_figure(fig, out / "contact_offsets.png")
        plt.close(fig)
        files.append("contact_offsets.png")
    return files


def _landing_plot(out: Path, cells: Cells, preset: R.Preset, plt, save) -> str:
    from matplotlib.patches import Circle, Rectangle

    from spikepingpong.runtime.plots import TARGET_COLOURS

    methods = R.SINGLE
    cols = 4
    rows_n = (len(methods) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.0 * cols, 3.2 * rows_n))
    for ax, m in zip(axes.ravel(), methods, strict=False):
        ax.add_patch(Rectangle((-C.HALF_WIDTH, 0), 2 * C.HALF_WIDTH, C.HALF_LENGTH, fc="#d8e6f3", ec="0.4"))
        for t in C.TARGET_NAMES:
            x, y = C.TARGETS[t]
            ax.add_patch(Circle((x, y), 0.30, fill=False, ec=TARGET_COLOURS[t], lw=1))
        for s in preset.seeds:
            rec = cells.get(R._eval_cell(preset, m, s))
            for t, _, lx, ly, _ in ([] if rec is None else rec["result"]["per_shot"]):
                if lx is not None:
                    ax.plot(lx, ly, ".", color=TARGET_COLOURS[t], ms=4)
        ax.set(title=m, xlim=(-0.9, 0.9), ylim=(-0.3, 1.6), aspect="equal")
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(methods):]:
        ax.axis("off")
    fig.suptitle("single-target landings (colour: the region aimed at; circles: 30 cm)")
    fig.tight_layout()
    save(fig, out / "landings_by_method.png")
    plt.close(fig)
    return "landings_by_method.png"


# -- the README's Results section ----------------------------------------------------------------------
README_BEGIN = "<!-- reproduce:results:begin (generated by 'spikepingpong reproduce --readme'; do not edit) -->"
README_END = "<!-- reproduce:results:end -->"


def readme_section(results: dict) -> str:
    """The README's Results section from a run's results.json: every table, ours beside the paper's, and
    the command that produced them."""
    walls = sum(t["wall_s"] for t in results["tables"].values())
    versions = sorted({v for t in results["tables"].values() for v in t.get("code_versions", [])})
    lines = [README_BEGIN, "## Results", "",
             f"`spikepingpong reproduce --preset {results['preset']}` ({results['preset_note']}; evaluation "
             f"seeds {', '.join(map(str, results['seeds']))}; code {', '.join(versions) or '-'}). Ours as "
             "mean ± sd over the seeds / the paper's (real robot; `-` where it reports none). "
             + results["setup"], ""]
    for t, info in results["tables"].items():
        lines += [f"**{t}**: {info['title']}", "", json_table_markdown(info), ""]
    lines += [f"Compute: {walls / 60:.0f} min over all cells (a cell shared by tables counted in each).",
              README_END]
    return "\n".join(lines)


def update_readme(path: Path | str, results: dict) -> None:
    """Replace the Results section of the README at `path` (between the markers), or append it; atomic."""
    from spikepingpong.runtime.runs import atomic_write_bytes

    path = Path(path)
    text = path.read_text()
    section = readme_section(results)
    if README_BEGIN in text and README_END in text:
        head, rest = text.split(README_BEGIN, 1)
        _, tail = rest.split(README_END, 1)
        text = head + section + tail
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    atomic_write_bytes(path, text.encode())
