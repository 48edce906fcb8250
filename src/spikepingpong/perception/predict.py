"""Hitting-plane predictors over timestamped 3-D measurements, and their evaluation on flights.

- System 1: the paper's EMA filter, then Algorithm 1 (drag-free, rebounds with restitution).
- Physics: the EKF on (p, v, w), its state rolled forward with the full physics to the plane; the
  uncertainty from 64 states drawn from the EKF's covariance, flown as one batch.

Both consume measurements only: (t, p) pairs, never the simulator's truth (this package does not
import `sim`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C
from spikepingpong.perception.ekf import BallEkf, EkfConfig
from spikepingpong.perception.ema import EmaFilter
from spikepingpong.perception.system1 import HitPrediction, NoHit, system1_predict
from spikepingpong.physics import BallState, EventKind, PhysicsParams, simulate

LEADS = (0.300, 0.200, 0.100)  # s before the crossing at which predictions are judged


def physics_predict(state_t: float, x: np.ndarray, P: np.ndarray | None, params: PhysicsParams,
                    y_hit: float = C.HITTING_PLANE_Y, samples: int = 64, rng: np.random.Generator | None = None,
                    dt: float = 1e-3) -> tuple[HitPrediction, np.ndarray, float]:
    """(prediction, point std (3,) m, time std s) by rolling the state x (9,) forward to the plane.

    dt is the integration step: events are located inside steps, so a coarse step loses little (on 200
    launcher-like states, 50 ms steps agree with 1 ms ones to 1.2e-3 mm and 2e-4 ms at the plane, with
    the same bounces) at 1/25 of the cost."""
    rng = rng or np.random.default_rng(0)
    xs = x[None]
    if P is not None and samples > 1:
        L = np.linalg.cholesky(P + 1e-12 * np.eye(9))
        xs = np.vstack([x, x + (L @ rng.standard_normal((9, samples - 1))).T])
    r = simulate(BallState(xs[:, 0:3], xs[:, 3:6], xs[:, 6:9]), params, 2.0, dt, stop_y=y_hit, stop_dir=-1.0)
    has, t, p = r.events.first(EventKind.PLANE, xs.shape[0])
    if not has[0]:
        miss = HitPrediction(np.full(3, np.nan), np.nan, 0, False, NoHit.NO_CROSSING)
        return miss, np.full(3, np.nan), np.nan
    spread = np.nanstd(p[has], axis=0) if has.sum() > 2 else np.full(3, np.nan)
    t_std = float(np.nanstd(t[has])) if has.sum() > 2 else np.nan
    bounces = int(r.events.count(EventKind.TABLE, xs.shape[0])[0])
    return HitPrediction(p[0], state_t + float(t[0]), bounces, True), spread, t_std


@dataclass(frozen=True)
class Flight:
    """A flight to judge predictions on: measurement times (N,) s and positions (N, 3) m, and where and
    when the true ball crosses the plane."""

    name: str
    t: np.ndarray
    z: np.ndarray
    cross_point: np.ndarray
    cross_time: float
    y_plane: float


def evaluate_flight(f: Flight, params: PhysicsParams, meas_sigma: float, leads=LEADS,
                    spin_prior=None) -> dict[str, dict]:
    """Errors of both predictors on one flight at each lead time: {lead: {system1: (mm, ms), physics: ...,
    ekf_spin: (w (3,) rad/s, its 1-sigma (3,))}}: the EKF's spin estimate and uncertainty at that lead.
    spin_prior: the EKF's initial spin prior (a SpinPrior; None: zero mean, 80 rad/s per axis)."""
    ema = EmaFilter()
    ekf = BallEkf(EkfConfig(meas_sigma=max(meas_sigma, 1e-4), params=params, spin_prior=spin_prior))
    out: dict[str, dict] = {}
    targets = sorted((f.cross_time - lead, lead) for lead in leads)
    k = 0
    for i in range(len(f.t)):
        s1 = ema.update(f.t[i], f.z[i])
        ekf.update(f.t[i], f.z[i])
        nxt = f.t[i + 1] if i + 1 < len(f.t) else np.inf
        while k < len(targets) and targets[k][0] < nxt:
            when, lead = targets[k]
            k += 1
            if f.t[i] > when + 1e-9 or s1 is None or ekf.x is None:
                continue
            a = system1_predict(s1.p, s1.v, s1.t, y_hit=f.y_plane)
            b, _, _ = physics_predict(ekf.t, ekf.x, None, params, y_hit=f.y_plane, samples=1)
            res: dict = {"ekf_spin": (ekf.x[6:9].copy(), np.sqrt(np.diag(ekf.P)[6:9]))}
            for name, pred in (("system1", a), ("physics", b)):
                if np.all(np.isfinite(pred.point)):
                    err = 1000 * float(np.hypot(*(pred.point - f.cross_point)[[0, 2]]))
                    res[name] = (err, 1000 * abs(pred.time - f.cross_time))
            out[f"{int(round(lead * 1000))}ms"] = res
    return out


def summarise(results: list[dict[str, dict]]) -> dict:
    """Median and p90 (mm), median |time error| (ms) and count, per lead and predictor."""
    table: dict[str, dict] = {}
    for lead in sorted({k for r in results for k in r}, key=lambda s: -int(s[:-2])):
        table[lead] = {}
        for name in ("system1", "physics"):
            vals = np.array([r[lead][name] for r in results if lead in r and name in r[lead]]).reshape(-1, 2)
            if len(vals) == 0:
                table[lead][name] = {"median_mm": None, "p90_mm": None, "time_ms": None, "n": 0}
                continue
            table[lead][name] = {"median_mm": float(np.median(vals[:, 0])),
                                 "p90_mm": float(np.percentile(vals[:, 0], 90)),
                                 "time_ms": float(np.median(vals[:, 1])), "n": int(len(vals))}
        spins = [r[lead]["ekf_spin"] for r in results if lead in r and "ekf_spin" in r[lead]]
        if spins:
            w = np.array([s[0] for s in spins])
            sg = np.array([s[1] for s in spins])
            table[lead]["ekf_spin"] = {"median_radps": np.median(w, 0).round(1).tolist(),
                                       "median_sigma_radps": np.median(sg, 0).round(1).tolist()}
    return table
