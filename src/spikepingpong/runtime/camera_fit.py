"""Fitting the camera model on the rendered pipeline, and comparing the two paths (`bench camera-model`).

`frame_rows(shots, runner)` reads every delivered frame of rendered sessions back against the truth:
the ball's true projection at mid-exposure, its blur and the share of its disc the arm hides (the arm
where the world drew it), and what the pipeline measured (the detection's pixel and radius, and the
centre depth `locate` derived, read back through the controller's calibrated pose). `fit` bins them
into a `CameraErrorModel`; `compare` runs the same shots through both paths.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from spikepingpong import constants as C
from spikepingpong.sim.camera_model import (
    BLUR_EDGES_PX,
    DIST_EDGES_M,
    OCCLUSION_EDGES,
    CameraErrorModel,
    _bin,
    blur_px,
    camera_signature,
    occlusion,
)

FIT_SEED = 30_000  # the shipped model's sessions; `compare` refuses to judge on it
MAX_SAMPLES_PER_BIN = 2000


def _q_at(shot, t: float) -> np.ndarray | None:
    ct = np.asarray(shot.run.cycles.t)
    if not len(ct):
        return None
    q = np.asarray(shot.run.cycles.q_true)
    return np.array([np.interp(t, ct, q[:, j]) for j in range(q.shape[1])])


def frame_rows(shots, camera, T_world_cam_calibrated: np.ndarray) -> list[dict]:
    """One row per delivered frame in which the ball was in the image: its blur, distance, occlusion,
    and the measurement's residual (du, dv, dr px, dz m) or a miss."""
    T_cam = np.linalg.inv(T_world_cam_calibrated)
    cfg = camera.config
    rows = []
    for s in shots:
        w = s.run.world
        for f in s.run.frames:
            p = w.ball_at(f.t_exposure)
            if p is None:
                continue
            u, v, z = camera.project(np.asarray(p))
            if not (z > 0.05 and 0 <= u < cfg.width and 0 <= v < cfg.height):
                continue
            q = _q_at(s, f.t_exposure + 0.5 * cfg.exposure_s)
            objects = w.arm_objects(q) if q is not None else []
            row = {"blur": blur_px(camera, w.ball_at, f.t_exposure), "z": float(z),
                   "occlusion": occlusion(camera, np.asarray(p), objects), "found": False}
            if f.detection is not None and f.p_meas is not None:
                z_meas = float(T_cam[2, :3] @ f.p_meas + T_cam[2, 3])  # the depth locate() gave the centre
                r_true = cfg.f_px * C.BALL_RADIUS / z
                row.update(found=True, residual=(f.detection.u - u, f.detection.v - v, f.detection.radius - r_true,
                                                 z_meas - z))
            rows.append(row)
    return rows


def fit(rows: list[dict], camera_cfg, provenance: dict, seed: int = 0) -> CameraErrorModel:
    """The error model of these frames: residuals per (blur, distance) bin (at most MAX_SAMPLES_PER_BIN,
    a seeded subsample), miss rates per (blur, occlusion) bin (a bin with no frame: its blur row's mean)."""
    rng = np.random.default_rng(seed)
    res: dict[tuple[int, int], list] = {}
    nb, no = len(BLUR_EDGES_PX) - 1, len(OCCLUSION_EDGES) - 1
    seen, missed = np.zeros((nb, no)), np.zeros((nb, no))
    for r in rows:
        b, o = _bin(r["blur"], BLUR_EDGES_PX), _bin(r["occlusion"], OCCLUSION_EDGES)
        seen[b, o] += 1
        if r["found"]:
            res.setdefault((b, _bin(r["z"], DIST_EDGES_M)), []).append(r["residual"])
        else:
            missed[b, o] += 1
    if not res:
        raise ValueError("no detection in these frames: nothing to fit")
    residuals = {}
    for key, lst in res.items():
        a = np.asarray(lst, float)
        if len(a) > MAX_SAMPLES_PER_BIN:
            a = a[rng.choice(len(a), MAX_SAMPLES_PER_BIN, replace=False)]
        residuals[key] = a
    rate = _miss_rates(seen, missed)
    prov = dict(provenance, frames=len(rows), detections=int(sum(r["found"] for r in rows)),
                frames_per_bin=seen.astype(int).tolist())
    return CameraErrorModel(residuals, rate, camera_signature(camera_cfg), prov)


MIN_FRAMES = 10  # frames a (blur, occlusion) bin needs for a miss rate of its own


def _miss_rates(seen: np.ndarray, missed: np.ndarray) -> np.ndarray:
    """Miss rates per (blur, occlusion) bin. A bin with fewer than MIN_FRAMES frames takes its occlusion
    column's rate pooled over blur (what hides the ball matters most), and a column with too few frames
    is interpolated between the columns that have them (so a wholly hidden ball stays missed)."""
    cols_seen, cols_missed = seen.sum(0), missed.sum(0)
    centres = 0.5 * (np.asarray(OCCLUSION_EDGES[:-1]) + np.minimum(np.asarray(OCCLUSION_EDGES[1:]), 1.0))
    have = cols_seen >= MIN_FRAMES
    if not have.any():
        have = cols_seen > 0
    col_rate = np.interp(centres, centres[have], cols_missed[have] / cols_seen[have])
    with np.errstate(invalid="ignore", divide="ignore"):
        own = missed / seen
    return np.where(seen >= MIN_FRAMES, own, col_rate[None, :])


def _run(config, executor=None, progress=None):
    from spikepingpong.runtime.session import run_session

    return run_session(config, executor=executor, progress=progress)


def fit_from_sessions(shots: int = 60, seed: int = FIT_SEED, scenario: str = "launcher-center-v0",
                      executor=None, progress=None) -> tuple[CameraErrorModel, dict]:
    """Run `shots` rendered shots (System 1, the fixed stroke, no spike window) and fit the model on them."""
    from spikepingpong.runtime.session import SessionConfig, SessionRunner
    from spikepingpong.version import code_version

    cfg = SessionConfig(shots=shots, seed=seed, scenario=scenario, spike=False, measure_spikes=False)
    runner = SessionRunner(replace(cfg, shots=1))  # the camera and the calibrated pose, as the sessions have
    res = _run(cfg, executor, progress)
    rows = frame_rows(res.shots, runner.camera, runner.T_world_cam)
    model = fit(rows, runner.camera.config, {"seed": seed, "shots": shots, "scenario": scenario,
                                             "code_version": code_version(), "predictor": "system1",
                                             "detector": "classical"}, seed)
    runner.close()
    false_pos = sum(f.detection is not None for s in res.shots for f in s.run.frames
                    if s.run.world.ball_at(f.t_exposure) is None)
    return model, {"frames": len(rows), "false_detections_without_a_ball": int(false_pos)}


def _quantiles(a) -> dict:
    a = np.asarray(a, float)
    return {"n": int(a.size), "median": float(np.median(a)) if a.size else None,
            "p90": float(np.percentile(a, 90)) if a.size else None}


def _errors(res) -> dict:
    """Per-frame 3-D measurement error (mm) and per-shot hit-point error of System 1 (mm), hit rate."""
    meas, aim = [], []
    for s in res.shots:
        w = s.run.world
        for f in s.run.frames:
            p = w.ball_at(f.t_exposure)
            if p is not None and f.p_meas is not None:
                meas.append(1000 * float(np.linalg.norm(f.p_meas - p)))
        if s.run.aim is not None and s.run.crossing is not None:
            aim.append(1000 * float(np.linalg.norm((s.run.aim - s.run.crossing[1])[[0, 2]])))
    return {"measurement_error_mm": np.asarray(meas), "hit_point_error_mm": np.asarray(aim),
            "hit_rate": res.summary["hit_rate"], "valid_shots": res.summary["valid_shots"]}


def compare(shots: int = 60, seed: int = 31_000, executor=None, progress=None, model_path=None) -> dict:
    """The same shots through the rendered camera and the camera model: quantiles of both error
    distributions, their two-sample Kolmogorov-Smirnov test, and the hit rates; `agree` when the medians
    and p90s are within 10 % of each other."""
    from scipy.stats import ks_2samp

    from spikepingpong.runtime.session import SessionConfig

    if seed == FIT_SEED:
        raise ValueError(f"seed {seed}: the shipped camera model was fitted on it; judge it on another seed")
    out: dict = {"shots": shots, "seed": seed}
    errs = {}
    for cam in ("rendered", "model"):
        cfg = SessionConfig(shots=shots, seed=seed, spike=False, measure_spikes=False, camera=cam,
                            camera_model="shipped" if model_path is None else str(model_path))
        errs[cam] = _errors(_run(cfg, executor, None if progress is None else (lambda i, s, c=cam: progress(c, s))))
    agree = True
    for key in ("measurement_error_mm", "hit_point_error_mm"):
        a, b = errs["rendered"][key], errs["model"][key]
        qa, qb = _quantiles(a), _quantiles(b)
        ratio = {q: (qb[q] / qa[q] if qa[q] and qb[q] is not None else None) for q in ("median", "p90")}
        ks = ks_2samp(a, b) if len(a) and len(b) else None
        ok = all(r is not None and abs(r - 1) <= 0.10 for r in ratio.values())
        agree &= ok
        out[key] = {"rendered": qa, "model": qb, "model_over_rendered": ratio, "within_10pct": ok,
                    "ks_statistic": None if ks is None else float(ks.statistic),
                    "ks_pvalue": None if ks is None else float(ks.pvalue)}
    out["hit_rate"] = {c: errs[c]["hit_rate"] for c in errs}
    out["agree"] = bool(agree)
    return out
