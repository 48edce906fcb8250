"""`spikepingpong bench prediction`: hitting-plane error of System 1 (EMA + Algorithm 1) and of the
physics predictor (EKF + full-physics rollout), 300, 200 and 100 ms before the crossing, on three
sources. Measurements are 60 Hz 3-D positions with 4 mm Gaussian noise per axis:

- simulated launcher shots with spin, each with its own randomised physics, seen through the full
  camera pipeline (rendered frames, the classical detector, depth, the ArUco-calibrated pose), and the
  same kind of shots as noisy 3-D points (4 mm);
- the real throws of the MPI files that the default parameter set was not identified from (its held-out
  throws), subsampled to 60 Hz (their own samples are the truth; the plane is the one `validate
  trajectories` uses, 0.2 m before the last sample);
- real DeepMind ball states (CC BY 4.0) flown to the hitting plane by our physics with randomised
  parameters (the predictor assumes the nominal ones: it is never scored on its own model).

The paper's System 1 figures (real robot, not this benchmark): MAE 44.13 mm, RMSE 50.62 mm.
"""

from __future__ import annotations

import numpy as np

from spikepingpong import constants as C
from spikepingpong.perception.predict import Flight, evaluate_flight, summarise
from spikepingpong.physics import DEFAULT, BallState, EventKind, simulate

RATE_HZ = 60.0
NOISE_M = 0.004
PAPER_SYSTEM1_FIGURES = {"mae_mm": 44.13, "rmse_mm": 50.62}  # the paper's System 1 contact error, real robot


def _flight_from_sim(name: str, state: BallState, params, rng, y_plane=C.HITTING_PLANE_Y) -> Flight | None:
    r = simulate(state, params, 2.0, record_every=1, stop_y=y_plane)
    has, tc, pc = r.events.first(EventKind.PLANE, 1)
    if not has[0] or r.events.count(EventKind.TABLE, 1)[0] > 1:
        return None
    ts = np.arange(0.0, tc[0], 1.0 / RATE_HZ)
    idx = np.round(ts / 1e-3).astype(int)
    z = r.positions[idx, 0] + rng.normal(0.0, NOISE_M, (len(idx), 3))
    return Flight(name, ts, z, pc[0], float(tc[0]), y_plane)


def launcher_flights(n: int, seed: int) -> list[Flight]:
    from spikepingpong.sim import make_scenario

    sc = make_scenario("launcher-center-v0")
    rng = np.random.default_rng(seed)
    shots = sc.shots(n, rng)
    out = []
    for i in range(n):
        one = BallState(shots.state.p[i:i + 1], shots.state.v[i:i + 1], shots.state.w[i:i + 1])
        f = _flight_from_sim(shots.labels[i], one, sc.physics(rng), rng)
        if f is not None:
            out.append(f)
    return out


def camera_flights(n: int, seed: int) -> list[Flight]:
    """Launcher shots seen through the full camera pipeline: rendered 60 Hz frames (blur, noise, drops,
    latency), the classical detector, the depth, and the calibrated camera pose."""
    from spikepingpong.perception.detect import ClassicalDetector, locate
    from spikepingpong.sim import make_scenario
    from spikepingpong.sim.camera import RgbdCamera, calibrated_camera
    from spikepingpong.sim.world import interpolate_path

    rng = np.random.default_rng(seed)
    cam = RgbdCamera(rng=np.random.default_rng(seed + 1))
    intr, T, _ = calibrated_camera(cam)  # the pipeline uses its own calibration
    det = ClassicalDetector()
    sc = make_scenario("launcher-center-v0")
    shots = sc.shots(n, rng)
    out = []
    for i in range(n):
        one = BallState(shots.state.p[i:i + 1], shots.state.v[i:i + 1], shots.state.w[i:i + 1])
        r = simulate(one, sc.physics(rng), 2.0, record_every=1, stop_y=C.HITTING_PLANE_Y)
        has, tc, pc = r.events.first(EventKind.PLANE, 1)
        if not has[0] or r.events.count(EventKind.TABLE, 1)[0] > 1:
            continue
        keep = r.times <= tc[0] + 1e-12
        times, pos = r.times[keep], r.positions[keep, 0]

        def ball_at(t: float, times=times, pos=pos) -> np.ndarray | None:
            return interpolate_path(times, pos, t)

        ts, zs = [], []
        for t in np.arange(0.0, tc[0], 1.0 / RATE_HZ):
            frame = cam.capture(float(t), ball_at)
            if frame is None:
                continue
            found = det(frame.bgr)
            if not found:
                continue
            p = locate(found[0], frame.depth, intr, T)
            if p is not None:
                ts.append(frame.t_exposure)
                zs.append(p)
        if len(ts) >= 5:
            out.append(Flight(shots.labels[i], np.array(ts), np.array(zs), pc[0], float(tc[0]), C.HITTING_PLANE_Y))
    return out


def deepmind_flights(n: int, seed: int) -> list[Flight]:
    """Real DeepMind ball states flown to the hitting plane, each with its own randomised physics (the
    predictor assumes the nominal DEFAULT: it is not scored on the model it uses)."""
    from spikepingpong.physics import RandomisationRanges
    from spikepingpong.sim.human import HumanShots

    shots = HumanShots.from_file()
    rng = np.random.default_rng(seed)
    state, ids = shots.sample(n, rng)
    ranges = RandomisationRanges()
    out = []
    for i in range(n):
        one = BallState(state.p[i:i + 1], state.v[i:i + 1], state.w[i:i + 1])
        f = _flight_from_sim(f"deepmind/{ids[i]}", one, ranges.sample(rng), rng)
        if f is not None:
            out.append(f)
    return out


def recorded_flights(path, seed: int = 0, frame: str | None = None) -> list[Flight]:
    """Flights from a recorded trajectory file (the layouts `validate trajectories` reads)."""
    from spikepingpong.eval.trajectories import load_throws
    from spikepingpong.eval.validate import PLANE_BACK, crossing

    throws, _ = load_throws(path, frame=frame)
    rng = np.random.default_rng(seed)
    if throws:  # say why no flight came of them, rather than return nothing
        from spikepingpong.eval.trajectories import TrajectoryError, unusable_reason

        if np.median([th.p[-1, 1] - th.p[0, 1] for th in throws]) >= 0:
            raise TrajectoryError(f"{path}: {unusable_reason(throws)}")
    out = []
    for th in throws:
        y_plane = th.p[-1, 1] + PLANE_BACK
        try:
            cross_p, cross_t = crossing(th, y_plane)
        except ValueError:
            continue
        ts = np.arange(0.0, cross_t, 1.0 / RATE_HZ)
        z = np.column_stack([np.interp(ts, th.t, th.p[:, k]) for k in range(3)]) + rng.normal(0, NOISE_M, (len(ts), 3))
        out.append(Flight(th.source, ts, z, cross_p, float(cross_t), float(y_plane)))
    return out


def evaluate(flights: list[Flight]) -> dict:
    return summarise([evaluate_flight(f, DEFAULT, NOISE_M) for f in flights])


def run(n_sim: int = 60, seed: int = 0) -> dict:
    from spikepingpong.sim.human import default_data_dir

    result = {"launcher_camera": evaluate(camera_flights(n_sim // 2, seed)),
              "launcher_sim": evaluate(launcher_flights(n_sim, seed)),
              "paper_system1_real_robot": PAPER_SYSTEM1_FIGURES}
    data = default_data_dir()
    mpi = [p for p in sorted((data / "mpi_ball_trajectories").glob("*.hdf5"))] if data.exists() else []
    if mpi:
        from spikepingpong.physics.sets import default_set

        # only the throws the default set was not fitted on: a predictor is not scored on its training data
        held = set(default_set().provenance.get("held_out", []))
        fitted = set(default_set().provenance.get("fitted", []))
        flights = [f for p in mpi for f in recorded_flights(p, seed) if f.name in held or f.name not in fitted]
        result["mpi_real_throws"] = evaluate(flights)
    if (data / "deepmind_ball_states" / "rallies.json").exists():
        result["deepmind_states"] = evaluate(deepmind_flights(n_sim, seed))
    return result


def rows(r: dict) -> list[tuple[str, str, str]]:
    out = []
    for src in ("launcher_camera", "launcher_sim", "mpi_real_throws", "deepmind_states"):
        if src not in r:
            continue
        for lead, t in r[src].items():
            a, b = t["system1"], t["physics"]
            if not a["n"] or not b["n"]:
                continue
            ratio = a["median_mm"] / b["median_mm"] if b["median_mm"] else float("inf")
            out.append((f"{src}, {lead} before (n={b['n']})",
                        f"physics {b['median_mm']:.1f} / p90 {b['p90_mm']:.1f} mm, {b['time_ms']:.1f} ms",
                        f"System 1 {a['median_mm']:.1f} / p90 {a['p90_mm']:.1f} mm, {a['time_ms']:.1f} ms "
                        f"({ratio:.1f}x)"))
    p = r["paper_system1_real_robot"]
    out.append(("paper's System 1 on the real robot", "", f"MAE {p['mae_mm']} mm, RMSE {p['rmse_mm']} mm"))
    return out
