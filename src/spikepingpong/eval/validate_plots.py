"""Pictures for `validate trajectories --plot`: measured vs fitted vs predicted, before and after the bounce."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spikepingpong.eval.trajectories import Throw
from spikepingpong.eval.validate import FIT_WINDOW, PLANE_BACK, _spin_args, _states, fit_initial_states
from spikepingpong.physics import simulate
from spikepingpong.physics.sets import ParamSet


def plot_throws(throws: list[Throw], pset: ParamSet, spin: str, out_dir: Path, count: int = 4) -> list[Path]:
    """Side (y-z) and top (y-x) views of `count` throws spread over the file: the samples the fit saw,
    the ones it did not, the fitted flight over the window and its prediction on to the plane."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spikepingpong.runtime.runs import atomic_save_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    pick = sorted(set(np.linspace(0, len(throws) - 1, min(count, len(throws))).round().astype(int)))
    chosen = [throws[i] for i in pick]
    fs, pri = _spin_args(spin, pset.spin_priors)
    x, _ = fit_initial_states(chosen, pset.params, fs, spin_priors=pri)
    horizon = max(float(th.t[-1]) for th in chosen) + 0.05
    r = simulate(_states(x), pset.params, horizon, record_every=1)
    assert r.positions is not None and r.times is not None
    fig, axes = plt.subplots(len(chosen), 2, figsize=(12, 3.2 * len(chosen)), squeeze=False)
    for row, (th, ax) in enumerate(zip(chosen, axes, strict=True)):
        seen = th.t <= FIT_WINDOW + 1e-9
        upto = r.times <= th.t[-1] + 1e-9
        fit_part = r.times <= FIT_WINDOW + 1e-9
        path = r.positions[:, row]
        plane = th.p[-1, 1] + PLANE_BACK
        for a, k, label in ((ax[0], 2, "z (m)"), (ax[1], 0, "x (m)")):
            a.plot(th.p[~seen, 1], th.p[~seen, k], ".", color="0.6", ms=3, label="measured (not fitted)")
            a.plot(th.p[seen, 1], th.p[seen, k], ".", color="k", ms=4, label=f"measured (first {FIT_WINDOW:.2f} s)")
            a.plot(path[fit_part, 1], path[fit_part, k], "-", color="tab:blue", lw=2, label="fitted")
            a.plot(path[upto & ~fit_part, 1], path[upto & ~fit_part, k], "-", color="tab:orange", lw=1.5,
                   label="predicted")
            a.axvline(plane, color="tab:red", ls=":", lw=1, label="validation plane")
            a.set_xlabel("y (m)")
            a.set_ylabel(label)
            a.invert_xaxis()  # the ball travels towards -y: left to right on the page
        w = x[row, 6:9]
        ax[0].set_title(f"{th.source}: side view, spin ({w[0]:.0f}, {w[1]:.0f}, {w[2]:.0f}) rad/s")
        ax[1].set_title("top view")
        if row == 0:
            ax[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{pset.name}, spin method '{spin}'")
    fig.tight_layout()
    name = Path(throws[0].source.rsplit(":", 1)[0]).stem
    path_out = out_dir / f"validate_{name}.png"
    atomic_save_figure(fig, path_out)
    plt.close(fig)
    return [path_out]
