"""System identification of the flight and bounce model from real trajectories.

Unknowns: the global coefficients (table restitution and its fall with impact speed, table friction,
drag, lift slope and saturation, spin decay) and, for every throw, its initial state (p0, v0, w0) at
its first sample. The cost is the robust (Huber) sum of squared position residuals over each whole
trajectory, before and after the bounce, at the measured times, plus Gaussian priors: a weak one on
each coefficient (its literature value and a wide spread) and the spin prior on each throw's spin
(spin enters the flight only through the lift, nearly as lift_slope x |w|, so without a prior the
two trade off freely). Minimised by Levenberg-Marquardt on the joint problem, with the per-throw blocks
eliminated by the Schur complement (bundle adjustment's layout): each iteration flies every throw
with its per-throw finite-difference probes as one batch, and once more per coefficient.

The reported uncertainty of a coefficient is the square root of its diagonal in the inverse of the
Schur complement (the per-throw unknowns marginalised), scaled by the fit's reduced chi-square; a
coefficient whose posterior spread is close to its prior's is not identified by the data, and the
report says so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from spikepingpong.eval.trajectories import Throw
from spikepingpong.eval.validate import _positions_at, fit_initial_states
from spikepingpong.physics import DEFAULT, BallState, PhysicsParams
from spikepingpong.physics.sets import GENERIC_ONLY, SpinPrior, SpinPriors, _same_launch


@dataclass(frozen=True)
class Prior:
    """A coefficient's prior N(mean, sigma^2), its hard bounds, and where the mean comes from."""

    mean: float
    sigma: float
    lo: float
    hi: float
    step: float  # finite-difference step
    source: str


# Priors are deliberately wide: they regularise what the data cannot see, they do not decide the fit.
PRIORS: dict[str, Prior] = {
    "table_restitution": Prior(0.91, 0.05, 0.5, 1.0, 1e-5,
                               "ITTF 2.1.3: a 30 cm drop rebounds about 23 cm (e about 0.88-0.91 with drag)"),
    "table_restitution_slope": Prior(0.0, 0.03, 0.0, 0.2, 1e-5,
                                     "none: the constant law unless the data asks for a fall with speed"),
    "table_friction": Prior(0.15, 0.15, 0.0, 1.0, 1e-5,
                            "Nakashima et al. 2010 0.10-0.25; DeepMind's identified MuJoCo model 0.1"),
    "drag_coefficient": Prior(0.47, 0.10, 0.1, 1.0, 1e-5,
                              "smooth sphere 0.47; DeepMind's MuJoCo ellipsoid fluid model: blunt 0.235 = C_D/2"),
    "lift_slope": Prior(1.4, 0.6, 0.0, 6.0, 1e-5, "Nakashima et al. / DESIGN §4: k_M about 0.0078"),
    "lift_max": Prior(0.4, 0.2, 0.05, 1.5, 1e-5, "C_L saturating near 0.4 in play (DESIGN §4)"),
    "spin_decay": Prior(0.005, 0.05, 0.0, 2.0, 1e-4, "DESIGN §4: lambda about 0.005 1/s"),
}
FITTED = tuple(PRIORS)
SIGMA_M = 0.002  # m, the nominal measurement noise that whitens the residuals (0.15 s windows fit to 1.7-1.9 mm
# RMS; whole trajectories leave more, model error, which the reduced chi-square then carries)
HUBER_K = np.inf  # plain least squares (a finite K makes it Huber): chosen on the training throws over K = 5 (10 mm)
_FD_LOCAL = np.r_[np.full(6, 1e-6), np.full(3, 1e-4)]  # m, m/s, rad/s


@dataclass(frozen=True)
class Identification:
    """What ``identify`` found. params: the fitted set; estimate/sigma: the fitted coefficients and their
    1-sigma uncertainty; prior_ratio: posterior sigma / prior sigma (near 1: not identified by the data);
    states (n, 9): each throw's p0, v0, w0; spin_sigma (n, 3): each throw's spin uncertainty; rms_mm (n,):
    each throw's fit RMS over its whole trajectory."""

    params: PhysicsParams
    estimate: dict[str, float]
    sigma: dict[str, float]
    prior_ratio: dict[str, float]
    states: np.ndarray
    spin_cov: np.ndarray
    rms_mm: np.ndarray
    reduced_chi2: float
    iterations: int
    throws: tuple[str, ...]

    @property
    def spin_sigma(self) -> np.ndarray:
        return np.sqrt(np.einsum("nii->ni", self.spin_cov))


@dataclass(frozen=True)
class _Data:
    times: np.ndarray  # (n, m) s, NaN padding
    meas: np.ndarray  # (n, m, 3) m
    valid: np.ndarray  # (n, m) bool


def _data(throws: list[Throw], window: float | None = None) -> _Data:
    keep = [th.t <= window + 1e-9 if window is not None else np.ones(th.t.size, bool) for th in throws]
    m = max(int(k.sum()) for k in keep)
    times = np.full((len(throws), m), np.nan)
    meas = np.zeros((len(throws), m, 3))
    for i, (th, k) in enumerate(zip(throws, keep, strict=True)):
        times[i, : k.sum()] = th.t[k]
        meas[i, : k.sum()] = th.p[k]
    return _Data(times, meas, np.isfinite(times))


def _whitened(x: np.ndarray, params: PhysicsParams, d: _Data) -> np.ndarray:
    """Residuals (k n, m, 3) / SIGMA_M of states x (k n, 9), zero at padding."""
    reps = x.shape[0] // d.times.shape[0]
    pred = _positions_at(BallState(x[:, 0:3], x[:, 3:6], x[:, 6:9]), params, np.tile(d.times, (reps, 1)))
    res = (pred - np.tile(d.meas, (reps, 1, 1))) / SIGMA_M
    return np.where(np.tile(d.valid, (reps, 1))[..., None], res, 0.0)


def _huber(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cost per throw (n,), IRLS weights (n, m)) of whitened residuals r (n, m, 3), per sample norm."""
    s = np.linalg.norm(r, axis=-1)
    cost = np.where(s <= HUBER_K, 0.5 * s * s, HUBER_K * (s - 0.5 * HUBER_K))
    weight = np.where(s <= HUBER_K, 1.0, HUBER_K / np.maximum(s, 1e-300))
    return cost.sum(1), weight


def _with(base: PhysicsParams, names: tuple[str, ...], g: np.ndarray) -> PhysicsParams:
    return base.replace(**{k: float(v) for k, v in zip(names, g, strict=True)})


def identify(throws: list[Throw], fitted: tuple[str, ...] = FITTED, base: PhysicsParams = DEFAULT,
             spin_priors: SpinPriors = GENERIC_ONLY, iterations: int = 40,
             progress: Callable[[int, float], None] | None = None) -> Identification:
    """Fit the coefficients `fitted` and every throw's initial state to whole trajectories."""
    if len(throws) < 2:
        raise ValueError(f"identification needs at least 2 throws, got {len(throws)}")
    unknown = set(fitted) - set(PRIORS)
    if unknown:
        raise ValueError(f"cannot fit {sorted(unknown)}; fittable: {list(PRIORS)}")
    n, G = len(throws), len(fitted)
    pri = [PRIORS[k] for k in fitted]
    mu_g = np.array([p.mean for p in pri])
    sig_g = np.array([p.sigma for p in pri])
    lo, hi = np.array([p.lo for p in pri]), np.array([p.hi for p in pri])
    h_g = np.array([p.step for p in pri])
    g = np.clip(np.array([getattr(base, k) for k in fitted], float), lo, hi)
    priors = [spin_priors.for_launch(th.launch) for th in throws]
    mu_w = np.array([p.mean for p in priors])
    L_w = np.array([p.sqrt_info for p in priors])  # (n, 3, 3)
    d = _data(throws)

    # a start for every throw: its first 0.3 s (before the bounce) under the base physics
    x, _ = fit_initial_states(throws, _with(base, fitted, g), fit_spin=True, window=0.3,
                              spin_priors=spin_priors)

    def total(x: np.ndarray, g: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        r = _whitened(x, _with(base, fitted, g), d)
        c, wgt = _huber(r)
        rs = np.einsum("nij,nj->ni", L_w, x[:, 6:9] - mu_w)
        rg = (g - mu_g) / sig_g
        return float(c.sum() + 0.5 * (rs * rs).sum() + 0.5 * (rg * rg).sum()), r, wgt

    def blocks(x: np.ndarray, g: np.ndarray, r0: np.ndarray, wgt: np.ndarray):
        """The data's Gauss-Newton blocks at (x, g): A (n, 9, 9), B (n, 9, G), C (G, G), bL (n, 9), bG (G,)."""
        params = _with(base, fitted, g)
        sw = np.sqrt(wgt)[..., None]
        rw = (r0 * sw).reshape(n, -1)  # IRLS-weighted residuals (n, 3m)
        probes = np.concatenate([x] + [x + _FD_LOCAL[j] * np.eye(9)[j] for j in range(9)])
        rp = _whitened(probes, params, d).reshape(10, n, -1, 3)
        J_L = np.stack([((rp[j + 1] - rp[0]) * sw).reshape(n, -1) / _FD_LOCAL[j] for j in range(9)], -1)
        J_G = np.empty((n, rw.shape[1], G))
        for j in range(G):
            gj = g.copy()
            gj[j] = gj[j] + h_g[j] if gj[j] + h_g[j] <= hi[j] else gj[j] - h_g[j]
            J_G[..., j] = ((_whitened(x, _with(base, fitted, gj), d) - r0) * sw).reshape(n, -1) / (gj[j] - g[j])
        return (np.einsum("nmi,nmj->nij", J_L, J_L), np.einsum("nmi,nmj->nij", J_L, J_G),
                np.einsum("nmi,nmj->ij", J_G, J_G), np.einsum("nmi,nm->ni", J_L, rw), np.einsum("nmi,nm->i", J_G, rw))

    prior_L = np.einsum("nki,nkj->nij", L_w, L_w)  # the spin prior's information (n, 3, 3)
    prior_G = np.diag(1.0 / sig_g**2)
    cost, r0, wgt = total(x, g)
    lam = 1e-3
    it = 0
    for it in range(1, iterations + 1):
        A, B, C, bL, bG = blocks(x, g, r0, wgt)
        A[:, 6:9, 6:9] += prior_L
        bL[:, 6:9] += np.einsum("nij,nj->ni", prior_L, x[:, 6:9] - mu_w)
        C = C + prior_G
        bG = bG + (g - mu_g) / sig_g**2
        accepted = small = False
        for _ in range(8):
            Ad = A + lam * np.einsum("nii->ni", A)[:, :, None] * np.eye(9)
            Cd = C + lam * np.diag(np.diag(C))
            AinvB = np.linalg.solve(Ad, B)
            Ainvb = np.linalg.solve(Ad, bL[..., None])[..., 0]
            S = Cd - np.einsum("nki,nkj->ij", B, AinvB)
            rhs = bG - np.einsum("nki,nk->i", B, Ainvb)
            dg = -np.linalg.solve(S, rhs)
            g_new = np.clip(g + dg, lo, hi)
            dg = g_new - g
            dx = -(Ainvb + np.einsum("nij,j->ni", AinvB, dg))
            x_new = x + dx
            cost_new, r_new, wgt_new = total(x_new, g_new)
            if cost_new < cost:
                small = cost - cost_new < 1e-6 * cost
                x, g, cost, r0, wgt = x_new, g_new, cost_new, r_new, wgt_new
                lam = max(lam * 0.3, 1e-9)
                accepted = True
                break
            lam *= 10.0
        if progress is not None:
            progress(it, cost)
        if not accepted or small:
            break

    # Uncertainty at the optimum (the Jacobians recomputed there): the data's information divided by the
    # reduced chi-square (the misfit inflates the noise, not the priors), plus the priors' information;
    # the per-throw blocks marginalised by the Schur complement.
    params = _with(base, fitted, g)
    n_obs = int(3 * d.valid.sum())
    data_cost = float(_huber(r0)[0].sum())
    dof = max(n_obs - 9 * n - G, 1)
    chi2 = 2.0 * data_cost / dof
    scale = 1.0 / max(chi2, 1.0)
    A, B, C, _, _ = blocks(x, g, r0, wgt)
    A = A * scale
    A[:, 6:9, 6:9] += prior_L
    B = B * scale
    C = C * scale + prior_G
    A_inv = np.linalg.inv(A)
    E = np.einsum("nij,njk->nik", A_inv, B)  # (n, 9, G)
    S_inv = np.linalg.inv(C - np.einsum("nki,nkj->ij", B, E))
    cov_x = A_inv + np.einsum("nig,gh,njh->nij", E, S_inv, E)
    sigma = np.sqrt(np.diag(S_inv))
    res_m = r0 * SIGMA_M
    rms = np.sqrt((res_m**2).sum((1, 2)) / np.maximum(d.valid.sum(1), 1) / 3)
    return Identification(
        params=params, estimate={k: float(v) for k, v in zip(fitted, g, strict=True)},
        sigma={k: float(s) for k, s in zip(fitted, sigma, strict=True)},
        prior_ratio={k: float(s / p.sigma) for k, s, p in zip(fitted, sigma, pri, strict=True)},
        states=x, spin_cov=cov_x[:, 6:9, 6:9], rms_mm=1000.0 * rms, reduced_chi2=chi2, iterations=it,
        throws=tuple(th.source for th in throws))


def launcher_priors(throws: list[Throw], ident: Identification, generic: SpinPrior,
                    floor_radps: float = 5.0) -> SpinPriors:
    """Spin priors per launcher setting from the identified spins of the throws fired with it.

    Mean: the settings' mean fitted spin; covariance: the spins' spread plus their mean fit
    uncertainty plus a floor (floor_radps^2 per axis). A setting seen once keeps the generic spread.
    """
    groups: dict[tuple[float, ...], list[int]] = {}
    for i, th in enumerate(throws):
        if th.launch is None:
            continue
        for key in groups:
            if _same_launch(key, th.launch):
                groups[key].append(i)
                break
        else:
            groups[th.launch] = [i]
    out = []
    for key, idx in groups.items():
        w = ident.states[idx, 6:9]
        fit_cov = ident.spin_cov[idx].mean(0)
        spread = np.cov(w.T) if len(idx) > 1 else generic.cov
        out.append((key, SpinPrior(w.mean(0), spread + fit_cov + floor_radps**2 * np.eye(3))))
    return SpinPriors(generic, tuple(out))


def holdout_split(throws: list[Throw], fraction: float, seed: int) -> tuple[list[Throw], list[Throw]]:
    """(training, held-out) throws: per file, round(fraction x n) throws drawn by a seeded permutation
    (at least one where fraction > 0 and the file has two or more), so every file is in both parts."""
    if not 0 <= fraction < 1:
        raise ValueError(f"holdout fraction: expected 0 <= f < 1, got {fraction}")
    by_file: dict[str, list[int]] = {}
    for i, th in enumerate(throws):
        by_file.setdefault(th.source.rsplit(":", 1)[0], []).append(i)
    rng = np.random.default_rng(seed)
    held: set[int] = set()
    for name in sorted(by_file):
        idx = by_file[name]
        k = int(round(fraction * len(idx)))
        if fraction > 0 and len(idx) >= 2:
            k = min(max(k, 1), len(idx) - 1)
        else:
            k = 0
        held.update(int(i) for i in rng.permutation(idx)[:k])
    return ([th for i, th in enumerate(throws) if i not in held], [th for i, th in enumerate(throws) if i in held])


def drop_rebound(params: PhysicsParams, height: float = 0.30) -> float:
    """Rebound height (m) of a ball dropped from rest `height` m above the table (ball bottom), no spin:
    the ITTF table test (rule 2.1.3: about 23 cm from 30 cm)."""
    from spikepingpong.physics import simulate
    from spikepingpong.physics.events import EventKind

    r0 = params.ball_radius
    s = BallState(np.array([[0.0, 0.3, height + r0]]), np.zeros((1, 3)), np.zeros((1, 3)))
    out = simulate(s, params, 1.2, record_every=1)
    assert out.positions is not None
    has, t, _ = out.events.first(EventKind.TABLE, 1)
    if not has[0]:
        raise ValueError("the dropped ball never reached the table")
    after = out.times > t[0]
    return float(out.positions[after, 0, 2].max() - r0)


def _file_of(th: Throw) -> str:
    return th.source.rsplit(":", 1)[0]


def _whole_rms_mm(throws: list[Throw], params: PhysicsParams, spin_priors: SpinPriors) -> np.ndarray:
    """Each throw's RMS (mm) over its whole trajectory with only its own start fitted (params fixed)."""
    x, _ = fit_initial_states(throws, params, fit_spin=True, window=0.3, spin_priors=spin_priors)
    _, rms = fit_initial_states(throws, params, fit_spin=True, window=np.inf, spin_priors=spin_priors, x0=x,
                                iterations=20)
    return 1000.0 * rms


def evaluate_set(throws: list[Throw], params: PhysicsParams, spin_priors: SpinPriors,
                 windows: tuple[float, ...] = (0.15, 0.25, 0.35), whole: bool = True) -> dict[str, dict]:
    """Per file: the validation plane's median error (mm) at each fit window with the set's spin priors
    ('prior') and with the generic prior only ('generic'), and the whole-trajectory fit RMS."""
    from spikepingpong.eval.validate import _spin_args, plane_errors

    out: dict[str, dict] = {}
    for name in sorted({_file_of(th) for th in throws}):
        part = [th for th in throws if _file_of(th) == name]
        row: dict = {"n": len(part)}
        for method in ("prior", "generic"):
            fs, pri = _spin_args(method, spin_priors)
            row[method] = {f"{w:.2f}": plane_errors(part, params, fs, spin_priors=pri, window=w).summary()["median_mm"]
                           for w in windows}
        if whole:
            row["whole_rms_mm"] = float(np.median(_whole_rms_mm(part, params, spin_priors)))
        out[name] = row
    return out


def _sha256(path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def identify_files(paths: list, holdout: float = 0.3, seed: int = 0, name: str = "mpi-identified",
                   iterations: int = 40, progress: Callable[[str], None] | None = None):
    """Identify a parameter set from trajectory files, holding out `holdout` of each file's throws.

    Returns (ParamSet, report). The report has the coefficients with their uncertainties, the fit, the
    spins, the held-out and training figures per file beside the literature set's, and the ITTF drop
    test; the ParamSet carries the same, with the files' hashes and the held-out throws as provenance.
    """
    from pathlib import Path

    from spikepingpong.eval.trajectories import load_throws
    from spikepingpong.physics.params import LITERATURE
    from spikepingpong.physics.sets import GENERIC_SPIN_PRIOR, ParamSet
    from spikepingpong.runtime.runs import code_version

    say = progress or (lambda _msg: None)
    throws: list[Throw] = []
    skipped: list[str] = []
    files = []
    seen: dict[str, str] = {}
    for p in paths:
        digest = _sha256(p)
        file_name = Path(p).name
        if digest in seen.values():
            raise ValueError(f"{p}: the same file was given twice (its content matches "
                             f"{next(k for k, v in seen.items() if v == digest)}); each throw may be fitted once")
        if file_name in seen:
            raise ValueError(f"{p}: two files named {file_name!r}: throws are named by file name, so held-out "
                             "throws could not be told apart; rename one")
        seen[file_name] = digest
        got, errors = load_throws(p)
        throws += got
        skipped += errors
        for e in errors:
            say(f"skipped {e}")
        files.append({"file": file_name, "sha256": digest, "throws": len(got), "skipped": len(errors)})
    train, held = holdout_split(throws, holdout, seed)
    if {th.source for th in train} & {th.source for th in held}:  # cannot happen by construction: guard it
        raise AssertionError("a throw is both fitted and held out")
    if len(train) < 2:
        raise ValueError(f"only {len(train)} throw(s) left to fit ({len(throws)} usable, {len(held)} held out, "
                         f"{len(skipped)} skipped); identification needs at least 2")
    say(f"{len(throws)} throws from {len(paths)} file(s): {len(train)} to fit, {len(held)} held out")
    ident = identify(train, base=LITERATURE, iterations=iterations,
                     progress=lambda i, c: say(f"iteration {i}: cost {c:.1f}"))
    # a coefficient the data does not identify keeps its literature value (the fit only pushed it
    # around inside its prior), rather than wherever the optimiser left it (for spin decay: its bound)
    kept = [k for k, r in ident.prior_ratio.items() if r >= 0.5]
    if kept:
        ident = replace(ident, params=ident.params.replace(**{k: getattr(LITERATURE, k) for k in kept}))
    priors = launcher_priors(train, ident, GENERIC_SPIN_PRIOR)
    say("scoring held-out and training throws")
    lit_priors = SpinPriors(GENERIC_SPIN_PRIOR)
    report: dict = {
        "name": name,
        "coefficients": {k: {"value": float(getattr(ident.params, k)), "fitted": ident.estimate[k],
                             "sigma": ident.sigma[k], "literature": getattr(LITERATURE, k),
                             "prior": [PRIORS[k].mean, PRIORS[k].sigma], "prior_source": PRIORS[k].source,
                             "identified": ident.prior_ratio[k] < 0.5} for k in ident.estimate},
        "fit": {"throws": len(train), "iterations": ident.iterations, "reduced_chi2": ident.reduced_chi2,
                "rms_mm_median": float(np.median(ident.rms_mm)), "rms_mm_p90": float(np.percentile(ident.rms_mm, 90))},
        "spin_by_launch": [{"launch": list(k), "mean_radps": p.mean.tolist(),
                            "sigma_radps": np.sqrt(np.diag(p.cov)).tolist()} for k, p in priors.by_launch],
        "spin_per_throw": [{"throw": s, "w_radps": ident.states[i, 6:9].round(2).tolist(),
                            "sigma_radps": ident.spin_sigma[i].round(2).tolist()} for i, s in enumerate(ident.throws)],
        "drop_rebound_cm": {"identified": 100 * drop_rebound(ident.params),
                            "literature": 100 * drop_rebound(LITERATURE), "ittf": 23.0},
        "skipped": skipped,
    }
    if held:
        report["held_out"] = {"identified": evaluate_set(held, ident.params, priors),
                              "literature": evaluate_set(held, LITERATURE, lit_priors, whole=False)}
    report["training"] = {"identified": evaluate_set(train, ident.params, priors, windows=(0.15,), whole=False)}
    provenance = {"files": files, "holdout_fraction": holdout, "seed": seed,
                  "held_out": [th.source for th in held], "fitted": [th.source for th in train],
                  "code_version": code_version(), "command": "spikepingpong identify physics"}
    uncertainty = {k: ident.sigma[k] for k in ident.estimate}
    figures = {k: report[k] for k in ("fit", "drop_rebound_cm", "held_out") if k in report}
    pset = ParamSet(name, ident.params, priors, uncertainty, provenance, figures)
    return pset, report
