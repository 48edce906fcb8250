"""`spikepingpong flights`: fire balls of a scenario with no robot and show where they go.

Each shot is an episode with its own randomised physics (the truth). For each, the table shows where
its first bounce is and where it crosses the robot's hitting plane, as flown by the truth, by our
physics model with nominal parameters, and by the paper's drag-free System 1 model. Both models are
flown from the *true* launch state, spin included: this isolates the model's error from the estimation
error. It is not an estimator's figure (no filter ever knows the launch state or the spin); the
estimators are judged by `bench prediction` and `predict-eval`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spikepingpong import constants as C
from spikepingpong.physics import DEFAULT, PAPER_SYSTEM1, BallState, EventKind, RandomisationRanges, Status, simulate
from spikepingpong.runtime.runs import atomic_save_figure, atomic_write_json, code_version, make_run_dir
from spikepingpong.sim import make_scenario

FLIGHT_S = 1.5  # s: long enough for every launcher shot to reach the hitting plane


@dataclass
class FlightsResult:
    run_dir: Path
    summary: dict


def _crossing(state: BallState, params) -> tuple[np.ndarray, np.ndarray]:
    r = simulate(state, params, FLIGHT_S, stop_y=C.HITTING_PLANE_Y)
    reached = r.final.status == Status.PLANE
    p = np.where(reached[:, None], r.final.p, np.nan)
    return reached, p


def run_flights(shots: int = 50, seed: int = 0, out: Path | str = "runs", scenario: str = "launcher-center-v0",
             progress: bool = True) -> FlightsResult:
    """Fly `shots` balls of `scenario` with seed `seed`; write plots and summary.json under `out`."""
    if shots < 1:
        raise ValueError(f"shots: expected at least 1, got {shots}")
    started = time.perf_counter()
    sc = make_scenario(scenario)
    rng = np.random.default_rng(seed)
    batch = sc.shots(shots, rng)
    run_dir = make_run_dir(out, "flights")

    paths, truth_bounce, truth_cross, statuses, params_used = [], [], [], [], []
    iterator = range(shots)
    prog = None
    if progress:
        from rich.progress import Progress

        prog = Progress(transient=True)
        prog.start()
        task = prog.add_task("flying shots", total=shots)
    try:
        for i in iterator:
            prm = sc.physics(rng)
            one = BallState(batch.state.p[i:i + 1], batch.state.v[i:i + 1], batch.state.w[i:i + 1])
            r = simulate(one, prm, FLIGHT_S, record_every=1, stop_y=C.HITTING_PLANE_Y)
            assert r.positions is not None
            n_keep = int(np.searchsorted(r.times, r.final.t if r.final.status[0] == Status.FLYING
                                         else (r.events.t.max() if r.events.t.size else r.final.t), side="right"))
            paths.append(np.vstack([r.positions[:n_keep, 0], r.final.p]))
            has, _, pb = r.events.first(EventKind.TABLE, 1)
            truth_bounce.append(pb[0])
            statuses.append(Status(int(r.final.status[0])).name.lower())
            truth_cross.append(r.final.p[0] if r.final.status[0] == Status.PLANE else np.full(3, np.nan))
            params_used.append(RandomisationRanges().drawn(prm))
            if prog is not None:
                prog.advance(task)
    finally:
        if prog is not None:
            prog.stop()
    truth_cross_a = np.array(truth_cross)
    _, ours = _crossing(batch.state, DEFAULT)
    _, paper = _crossing(batch.state, PAPER_SYSTEM1)
    err_ours = 1000 * np.linalg.norm((ours - truth_cross_a)[:, [0, 2]], axis=1)
    err_paper = 1000 * np.linalg.norm((paper - truth_cross_a)[:, [0, 2]], axis=1)

    per_shot = []
    for i in range(shots):
        v, w = batch.state.v[i], batch.state.w[i]
        per_shot.append({
            "shot": i, "setting": batch.labels[i], "speed_mps": float(np.linalg.norm(v)),
            "spin_radps": float(np.linalg.norm(w)), "outcome": statuses[i],
            "bounce_xy_m": _clean(truth_bounce[i][:2]), "cross_truth_xz_m": _clean(truth_cross_a[i, [0, 2]]),
            "cross_ours_xz_m": _clean(ours[i, [0, 2]]), "cross_paper_xz_m": _clean(paper[i, [0, 2]]),
            "error_ours_mm": _num(err_ours[i]), "error_paper_mm": _num(err_paper[i]), "physics": params_used[i],
        })
    summary = {
        "job": "flights", "scenario": scenario, "shots": shots, "seed": seed, "code_version": code_version(),
        "hitting_plane_y_m": C.HITTING_PLANE_Y,
        "reached_hitting_plane": int(np.isfinite(truth_cross_a[:, 0]).sum()),
        "outcomes": {k: statuses.count(k) for k in sorted(set(statuses))},
        "hitting_plane_error_mm": {"ours_nominal": _stats(err_ours), "paper_system1": _stats(err_paper)},
        "wall_time_s": time.perf_counter() - started,
        "per_shot": per_shot,
    }
    _plots(run_dir, paths, np.array(truth_bounce), truth_cross_a, ours, paper)
    atomic_write_json(run_dir / "summary.json", summary)
    return FlightsResult(run_dir, summary)


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def _clean(a: np.ndarray) -> list[float | None]:
    return [_num(float(x)) for x in a]


def _stats(e: np.ndarray) -> dict:
    ok = e[np.isfinite(e)]
    if ok.size == 0:
        return {"median": None, "p90": None, "n": 0}
    return {"median": float(np.median(ok)), "p90": float(np.percentile(ok, 90)), "n": int(ok.size)}


def _table_outline(ax, top: bool) -> None:
    if top:
        hw, hl = C.HALF_WIDTH, C.HALF_LENGTH
        ax.plot([-hw, hw, hw, -hw, -hw], [-hl, -hl, hl, hl, -hl], color="0.2", lw=1.5)
        ax.plot([-C.NET_HALF_LENGTH, C.NET_HALF_LENGTH], [0, 0], color="0.4", lw=2.5, label="net")
        ax.axhline(C.HITTING_PLANE_Y, color="tab:purple", ls="--", lw=1, label="hitting plane")
        for name, (tx, ty) in C.TARGETS.items():
            ax.text(tx, ty, name, ha="center", va="center", color="0.5", fontsize=12)
    else:
        ax.plot([-C.HALF_LENGTH, C.HALF_LENGTH], [0, 0], color="0.2", lw=2)
        ax.plot([0, 0], [0, C.NET_HEIGHT], color="0.4", lw=2.5)
        ax.axvline(C.HITTING_PLANE_Y, color="tab:purple", ls="--", lw=1)


def _plots(run_dir: Path, paths, bounce, truth, ours, paper) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 8))
    _table_outline(ax, top=True)
    for pth in paths:
        ax.plot(pth[:, 0], pth[:, 1], color="tab:blue", alpha=0.35, lw=0.8)
    ax.scatter(bounce[:, 0], bounce[:, 1], s=12, color="tab:orange", label="first bounce", zorder=3)
    ax.scatter(truth[:, 0], truth[:, 1], s=10, color="k", label="truth at hitting plane", zorder=3)
    ax.set(xlabel="x (m)", ylabel="y (m)", title="Top view: launcher shots", aspect="equal")
    ax.legend(loc="upper right", fontsize=8)
    atomic_save_figure(fig, run_dir / "top_view.png")
    plt.close(fig)

    fig, ax = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [2.4, 1]})
    _table_outline(ax[0], top=False)
    for pth in paths:
        ax[0].plot(pth[:, 1], pth[:, 2], color="tab:blue", alpha=0.35, lw=0.8)
    ax[0].scatter(bounce[:, 1], bounce[:, 2], s=10, color="tab:orange", label="first bounce")
    ax[0].set(xlabel="y (m)", ylabel="z (m)", title="Side view")
    ax[0].legend(fontsize=8)
    ax[1].scatter(truth[:, 0], truth[:, 2], s=14, color="k", label="truth")
    ax[1].scatter(ours[:, 0], ours[:, 2], s=14, marker="x", color="tab:green", label="our physics (nominal)")
    ax[1].scatter(paper[:, 0], paper[:, 2], s=14, marker="+", color="tab:red", label="paper System 1 (drag-free)")
    ax[1].set(xlabel="x (m)", ylabel="z (m)", title="Crossing the hitting plane")
    ax[1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15))
    atomic_save_figure(fig, run_dir / "side_view.png")
    plt.close(fig)


def print_flights(result: FlightsResult) -> None:
    """The results table, one row a shot, and where the run was written."""
    from rich.console import Console
    from rich.table import Table

    s = result.summary
    t = Table(title=f"{s['scenario']}: {s['shots']} shots, seed {s['seed']}; hitting-plane error of our physics "
                    "model (nominal) and the paper's drag-free model, both flown from the true launch state "
                    "(the models, not estimators), against the truth")
    t.caption = "speed m/s, spin rad/s, positions m, errors mm"
    for col in ("#", "setting", "speed", "spin", "bounce x,y", "plane x,z", "ours", "paper"):
        t.add_column(col, justify="right", no_wrap=True)

    def pair(a) -> str:
        return "-" if a[0] is None else f"{a[0]:+.2f},{a[1]:+.2f}"

    for r in s["per_shot"]:
        t.add_row(str(r["shot"]), r["setting"], f"{r['speed_mps']:.2f}", f"{r['spin_radps']:.0f}",
                  pair(r["bounce_xy_m"]), pair(r["cross_truth_xz_m"]) if r["outcome"] == "plane" else r["outcome"],
                  "-" if r["error_ours_mm"] is None else f"{r['error_ours_mm']:.1f}",
                  "-" if r["error_paper_mm"] is None else f"{r['error_paper_mm']:.1f}")
    con = Console()
    con.print(t)
    e = s["hitting_plane_error_mm"]
    con.print(f"hitting plane y = {s['hitting_plane_y_m']:.2f} m; "
              f"reached by {s['reached_hitting_plane']}/{s['shots']}; outcomes {s['outcomes']}")
    for k, lab in (("ours_nominal", "our model from the true launch"),
                   ("paper_system1", "drag-free from the true launch")):
        if e[k]["n"]:
            con.print(f"  {lab:34s} median {e[k]['median']:7.1f} mm   p90 {e[k]['p90']:7.1f} mm")
    con.print(f"wrote {result.run_dir} in {s['wall_time_s']:.1f} s")
