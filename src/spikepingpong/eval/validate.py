"""Validating the physics on real flights: fit each throw's start, fly it on, compare at a plane.

For each throw: the initial state (position, velocity, optionally spin) is fitted by least squares
through the physics to the first FIT_WINDOW s of samples; the fitted ball then flies on through the
bounce to the plane y = y_last + PLANE_BACK that the measured ball crosses 0.2 m before its last
sample. The error is the distance, in that plane, between where the model and the measurement cross.
The same is done with the drag-free paper model (``paper-system1``) for comparison.

All throws are fitted together: each Levenberg-Marquardt iteration flies every throw and its
finite-difference perturbations as one batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikepingpong.eval.trajectories import Throw
from spikepingpong.physics import DEFAULT, DT, PAPER_SYSTEM1, BallState, PhysicsParams, Status, simulate

FIT_WINDOW = 0.15  # s of flight used to fit the initial state
PLANE_BACK = 0.20  # m: the comparison plane lies this far back along y from the last sample
_FD_STEP = 1e-6  # finite-difference step (m, m/s, rad/s)


@dataclass(frozen=True)
class PlaneErrors:
    """Per-throw crossing errors (mm) of one model; NaN where the model never reached the plane."""

    error_mm: np.ndarray
    fit_rms_mm: np.ndarray

    def summary(self) -> dict[str, float | int]:
        ok = self.error_mm[np.isfinite(self.error_mm)]
        if ok.size == 0:
            return {"median_mm": float("nan"), "p90_mm": float("nan"), "max_mm": float("nan"), "n": 0,
                    "unreached": int(self.error_mm.size)}
        return {"median_mm": float(np.median(ok)), "p90_mm": float(np.percentile(ok, 90)),
                "max_mm": float(ok.max()), "n": int(ok.size), "unreached": int(self.error_mm.size - ok.size),
                "fit_rms_mm": float(np.median(self.fit_rms_mm))}


def _positions_at(state: BallState, params: PhysicsParams, times: np.ndarray) -> np.ndarray:
    """Positions (n, M, 3) of the n balls at their own times (n, M) s, by cubic Hermite on the 1 ms grid."""
    horizon = float(np.nanmax(times)) + 2 * DT
    r = simulate(state, params, horizon, record_every=1)
    assert r.positions is not None and r.velocities is not None
    tt = np.nan_to_num(times, nan=0.0)
    k = np.clip(np.floor(tt / DT).astype(int), 0, r.positions.shape[0] - 2)
    tau = tt / DT - k
    n = state.n
    rows = np.arange(n)[:, None]
    p0, p1 = r.positions[k, rows], r.positions[k + 1, rows]
    v0, v1 = r.velocities[k, rows], r.velocities[k + 1, rows]
    t2, t3 = (tau * tau)[..., None], (tau * tau * tau)[..., None]
    tau3 = tau[..., None]
    return ((2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + tau3) * DT * v0 + (3 * t2 - 2 * t3) * p1
            + (t3 - t2) * DT * v1)


def _states(x: np.ndarray) -> BallState:
    w = x[:, 6:9] if x.shape[1] == 9 else np.zeros((x.shape[0], 3))
    return BallState(x[:, 0:3], x[:, 3:6], w)


def fit_initial_states(throws: list[Throw], params: PhysicsParams, fit_spin: bool = False,
                       iterations: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """(x (n, 6 or 9): p0, v0[, w0] at each throw's first sample; fit RMS (n,) m) by batched LM."""
    n = len(throws)
    window = [th.t <= FIT_WINDOW + 1e-9 for th in throws]
    m = max(int(w.sum()) for w in window)
    times = np.full((n, m), np.nan)
    meas = np.zeros((n, m, 3))
    for i, (th, w) in enumerate(zip(throws, window, strict=True)):
        times[i, : w.sum()] = th.t[w]
        meas[i, : w.sum()] = th.p[w]
    valid = np.isfinite(times)
    k = 9 if fit_spin else 6
    x = np.zeros((n, k))
    for i, th in enumerate(throws):  # start: first sample, velocity from a quadratic fit of the window
        tw, pw = th.t[window[i]], th.p[window[i]]
        coef = np.polyfit(tw, pw, 2)
        x[i, 0:3] = np.polyval(coef, 0.0)
        x[i, 3:6] = coef[1]
    lam = np.full(n, 1e-3)

    def residual(xs: np.ndarray) -> np.ndarray:
        pred = _positions_at(_states(xs), params, np.tile(times, (xs.shape[0] // n, 1)))
        res = pred - np.tile(meas, (xs.shape[0] // n, 1, 1))
        return np.where(np.tile(valid, (xs.shape[0] // n, 1))[..., None], res, 0.0).reshape(xs.shape[0], -1)

    r = residual(x)
    cost = (r * r).sum(1)
    for _ in range(iterations):
        probes = np.concatenate([x] + [x + _FD_STEP * np.eye(k)[j] for j in range(k)])
        rp = residual(probes).reshape(k + 1, n, -1)
        J = np.stack([(rp[j + 1] - rp[0]) / _FD_STEP for j in range(k)], axis=-1)  # (n, 3m, k)
        JtJ = np.einsum("nmi,nmj->nij", J, J)
        g = np.einsum("nmi,nm->ni", J, rp[0])
        A = JtJ + lam[:, None, None] * np.einsum("nii->ni", JtJ)[:, :, None] * np.eye(k)
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        x_new = x + step
        r_new = residual(x_new)
        cost_new = (r_new * r_new).sum(1)
        better = cost_new < cost
        x = np.where(better[:, None], x_new, x)
        cost = np.where(better, cost_new, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0)
        if np.all(np.abs(step) < 1e-9):
            break
    return x, np.sqrt(cost / (3 * valid.sum(1)))


def crossing(throw: Throw, y_plane: float) -> tuple[np.ndarray, float]:
    """(point (3,) m, time s) where the measured ball crosses y = y_plane last, by linear interpolation."""
    y = throw.p[:, 1] - y_plane
    idx = np.flatnonzero(y[:-1] * y[1:] <= 0)
    if idx.size == 0:
        raise ValueError(f"{throw.source}: never crosses y = {y_plane:.3f} m")
    j = idx[-1]
    f = y[j] / (y[j] - y[j + 1]) if y[j] != y[j + 1] else 0.0
    return throw.p[j] + f * (throw.p[j + 1] - throw.p[j]), float(throw.t[j] + f * (throw.t[j + 1] - throw.t[j]))


def measured_crossing(throw: Throw, y_plane: float) -> np.ndarray:
    """Where (x, z) the measured ball crosses y = y_plane last."""
    return crossing(throw, y_plane)[0][[0, 2]]


def plane_errors(throws: list[Throw], params: PhysicsParams, fit_spin: bool = False) -> PlaneErrors:
    """Fit every throw with `params`, fly it to its comparison plane, and measure the miss there."""
    x, rms = fit_initial_states(throws, params, fit_spin)
    y_plane = np.array([th.p[-1, 1] + PLANE_BACK for th in throws])
    horizon = max(float(th.t[-1]) for th in throws) + 0.5
    out = simulate(_states(x), params, horizon, stop_y=y_plane, stop_dir=-1.0)
    err = np.full(len(throws), np.nan)
    for i, th in enumerate(throws):
        if out.final.status[i] == Status.PLANE:
            pred = out.final.p[i, [0, 2]]
            err[i] = 1000.0 * float(np.linalg.norm(pred - measured_crossing(th, y_plane[i])))
    return PlaneErrors(err, 1000.0 * rms)


def validate(throws: list[Throw], fit_spin: bool = False, params: PhysicsParams = DEFAULT) -> dict:
    """Our physics beside the paper's drag-free model on the same throws."""
    if not throws:
        raise ValueError("no usable throws to validate")
    from spikepingpong.eval.trajectories import unusable_reason

    ours = plane_errors(throws, params, fit_spin)
    if not np.isfinite(ours.error_mm).any():
        raise ValueError(f"no throw could be scored: {unusable_reason(throws)}")
    paper = plane_errors(throws, PAPER_SYSTEM1, fit_spin=False)
    return {"ours": ours.summary(), "paper_system1": paper.summary(),
            "per_throw": [{"throw": th.source, "ours_mm": _num(a), "paper_system1_mm": _num(b)}
                          for th, a, b in zip(throws, ours.error_mm, paper.error_mm, strict=True)]}


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None
