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
from spikepingpong.physics import DT, PAPER_SYSTEM1, BallState, PhysicsParams, Status, simulate
from spikepingpong.physics.sets import SpinPriors

FIT_WINDOW = 0.15  # s of flight used to fit the initial state
PLANE_BACK = 0.20  # m: the comparison plane lies this far back along y from the last sample
_FD_STEP = 1e-6  # finite-difference step (m, m/s, rad/s)


@dataclass(frozen=True)
class PlaneErrors:
    """Per-throw crossing errors (mm) of one model; NaN where the model never reached the plane."""

    error_mm: np.ndarray
    fit_rms_mm: np.ndarray
    states: np.ndarray | None = None  # (n, 9) the fitted p0, v0, w0, when asked for
    spin_sigma: np.ndarray | None = None  # (n, 3) rad/s, the fitted spin's 1-sigma uncertainty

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


_SIGMA_M = 0.002  # m: the measurement noise that weighs the spin prior against the positions


def fit_initial_states(throws: list[Throw], params: PhysicsParams, fit_spin: bool = False,
                       iterations: int = 25, window: float = FIT_WINDOW,
                       spin_priors: SpinPriors | None = None,
                       x0: np.ndarray | None = None, cov_out: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(x (n, 9): p0, v0, w0 at each throw's first sample; fit RMS (n,) m) by batched LM on the first
    `window` s. Without fit_spin, w0 = 0. With it, w0 is fitted with the spin prior of each throw's
    launcher setting (``spin_priors.for_launch``; None: no prior, the plain least-squares fit).
    x0 (n, 9): a start; by default the first sample and a quadratic fit's velocity (fine for a window
    before the bounce, not across it). cov_out, if a list, receives the states' covariance (n, k, k):
    Gauss-Newton, the data's information divided by each fit's misfit (RMS / SIGMA_M)^2 when above 1,
    the prior's as it is."""
    n = len(throws)
    keep = [th.t <= window + 1e-9 for th in throws]
    m = max(int(w.sum()) for w in keep)
    times = np.full((n, m), np.nan)
    meas = np.zeros((n, m, 3))
    for i, (th, w) in enumerate(zip(throws, keep, strict=True)):
        times[i, : w.sum()] = th.t[w]
        meas[i, : w.sum()] = th.p[w]
    valid = np.isfinite(times)
    k = 9 if fit_spin else 6
    x = np.zeros((n, k))
    mu = np.zeros((n, 3))
    L = np.zeros((n, 3, 3))  # sqrt-information of the spin prior, in units of the position residual (m)
    if fit_spin and spin_priors is not None:
        pri = [spin_priors.for_launch(th.launch) for th in throws]
        mu = np.array([p.mean for p in pri])
        L = np.array([p.sqrt_info for p in pri]) * _SIGMA_M
        x[:, 6:9] = mu
    for i, th in enumerate(throws):  # start: first sample, velocity from a quadratic fit of the window
        tw, pw = th.t[keep[i]], th.p[keep[i]]
        coef = np.polyfit(tw, pw, 2)
        x[i, 0:3] = np.polyval(coef, 0.0)
        x[i, 3:6] = coef[1]
    if x0 is not None:
        x = np.array(x0, float)[:, :k].copy()
    lam = np.full(n, 1e-3)

    def residual(xs: np.ndarray) -> np.ndarray:
        reps = xs.shape[0] // n
        pred = _positions_at(_states(xs), params, np.tile(times, (reps, 1)))
        res = pred - np.tile(meas, (reps, 1, 1))
        res = np.where(np.tile(valid, (reps, 1))[..., None], res, 0.0).reshape(xs.shape[0], -1)
        if k == 9:  # the spin prior as three more residuals per throw
            prior = np.einsum("nij,nj->ni", np.tile(L, (reps, 1, 1)), xs[:, 6:9] - np.tile(mu, (reps, 1)))
            res = np.concatenate([res, prior], axis=1)
        return res

    fd = np.r_[np.full(6, _FD_STEP), np.full(3, 1e2 * _FD_STEP)][:k]
    r = residual(x)
    cost = (r * r).sum(1)
    for _ in range(iterations):
        probes = np.concatenate([x] + [x + fd[j] * np.eye(k)[j] for j in range(k)])
        rp = residual(probes).reshape(k + 1, n, -1)
        J = np.stack([(rp[j + 1] - rp[0]) / fd[j] for j in range(k)], axis=-1)  # (n, 3m [+3], k)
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
    r = residual(x)[:, : 3 * m]
    rms = np.sqrt((r * r).sum(1) / (3 * valid.sum(1)))
    if cov_out is not None:
        probes = np.concatenate([x] + [x + fd[j] * np.eye(k)[j] for j in range(k)])
        rp = residual(probes).reshape(k + 1, n, -1)
        J = np.stack([(rp[j + 1] - rp[0]) / fd[j] for j in range(k)], axis=-1) / _SIGMA_M  # whitened
        misfit = np.maximum(rms / _SIGMA_M, 1.0) ** 2  # a fit worse than the noise inflates the data's part only
        info = (np.einsum("nmi,nmj->nij", J[:, : 3 * m], J[:, : 3 * m]) / misfit[:, None, None]
                + np.einsum("nmi,nmj->nij", J[:, 3 * m:], J[:, 3 * m:]))
        cov_out.append(np.linalg.inv(info))
    if k == 6:
        x = np.c_[x, np.zeros((n, 3))]
    return x, rms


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


SPIN_METHODS = ("prior", "generic", "none", "free")
WINDOWS = (0.15, 0.25, 0.35)  # s: the fit windows reported beside the headline one (a robot sees 0.3-0.5 s)


def _spin_args(spin: str, spin_priors: SpinPriors) -> tuple[bool, SpinPriors | None]:
    """(fit_spin, priors) for a spin method: 'prior' the launcher's prior where the set knows the
    throw's settings, else the generic one; 'generic' always the generic prior; 'none' no spin;
    'free' spin fitted by least squares alone (no prior)."""
    if spin == "prior":
        return True, spin_priors
    if spin == "generic":
        return True, SpinPriors(spin_priors.generic)
    if spin == "none":
        return False, None
    if spin == "free":
        return True, None
    raise ValueError(f"spin: expected one of {SPIN_METHODS}, got {spin!r}")


def plane_errors(throws: list[Throw], params: PhysicsParams, fit_spin: bool = False, *,
                 spin_priors: SpinPriors | None = None, window: float = FIT_WINDOW,
                 with_states: bool = False) -> PlaneErrors:
    """Fit every throw's first `window` s with `params`, fly it to its comparison plane, measure the miss."""
    cov: list = []
    x, rms = fit_initial_states(throws, params, fit_spin, window=window, spin_priors=spin_priors,
                                cov_out=cov if with_states else None)
    spin_sigma = None
    if with_states:
        spin_sigma = (np.sqrt(np.einsum("nii->ni", cov[0])[:, 6:9]) if fit_spin else np.zeros((len(throws), 3)))
    y_plane = np.array([th.p[-1, 1] + PLANE_BACK for th in throws])
    horizon = max(float(th.t[-1]) for th in throws) + 0.5
    out = simulate(_states(x), params, horizon, stop_y=y_plane, stop_dir=-1.0)
    err = np.full(len(throws), np.nan)
    for i, th in enumerate(throws):
        if out.final.status[i] == Status.PLANE:
            pred = out.final.p[i, [0, 2]]
            err[i] = 1000.0 * float(np.linalg.norm(pred - measured_crossing(th, y_plane[i])))
    return PlaneErrors(err, 1000.0 * rms, x if with_states else None, spin_sigma)


def validate(throws: list[Throw], fit_spin: bool | None = None, params: PhysicsParams | None = None, *,
             spin: str = "prior", spin_priors: SpinPriors | None = None,
             windows: tuple[float, ...] = WINDOWS) -> dict:
    """Our physics beside the paper's drag-free model on the same throws.

    The headline (``ours``) fits the first FIT_WINDOW s with the spin method `spin` (default: the spin
    prior of the throw's launcher settings if the parameter set knows them, else the generic prior of
    real spins); ``by_window`` repeats it for each window; ``spin_methods`` gives every method at the
    headline window. fit_spin (the older switch): True is 'free', False is 'none'.
    """
    if not throws:
        raise ValueError("no usable throws to validate")
    from spikepingpong.eval.trajectories import unusable_reason

    if fit_spin is not None:
        spin = "free" if fit_spin else "none"
    if params is None or spin_priors is None:
        from spikepingpong.physics.sets import default_set

        dflt = default_set()
        params = dflt.params if params is None else params
        spin_priors = dflt.spin_priors if spin_priors is None else spin_priors
    fs, pri = _spin_args(spin, spin_priors)
    ours = plane_errors(throws, params, fs, spin_priors=pri, with_states=True)
    if not np.isfinite(ours.error_mm).any():
        raise ValueError(f"no throw could be scored: {unusable_reason(throws)}")
    paper = plane_errors(throws, PAPER_SYSTEM1, fit_spin=False)
    by_window = {}
    for w in windows:
        if abs(w - FIT_WINDOW) < 1e-12:
            by_window[f"{w:.2f}"] = ours.summary()
        else:
            by_window[f"{w:.2f}"] = plane_errors(throws, params, fs, spin_priors=pri, window=w).summary()
    methods = {}
    for m in SPIN_METHODS:
        if m == spin:
            methods[m] = ours.summary()
        else:
            f2, p2 = _spin_args(m, spin_priors)
            methods[m] = plane_errors(throws, params, f2, spin_priors=p2).summary()
    assert ours.states is not None and ours.spin_sigma is not None
    return {"ours": ours.summary(), "paper_system1": paper.summary(), "spin": spin,
            "window_s": FIT_WINDOW, "by_window": by_window, "spin_methods": methods,
            "launcher_prior_used": sum(spin == "prior" and spin_priors.knows(th.launch) for th in throws),
            "per_throw": [{"throw": th.source, "ours_mm": _num(a), "paper_system1_mm": _num(b),
                           "spin_radps": [round(float(c), 2) for c in x[6:9]],
                           "spin_sigma_radps": [round(float(c), 2) for c in sg]}
                          for th, a, b, x, sg in zip(throws, ours.error_mm, paper.error_mm, ours.states,
                                                     ours.spin_sigma, strict=True)]}


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None
