"""`spikepingpong bench physics`: how fast the compiled physics flies balls, and how close it stays to
the scalar reference.

A batch of 10,000 one-second flights with one table bounce each (drawn below so that 99.9 % of them
bounce exactly once and are still flying at 1 s), on the 1 ms RK4 grid with in-step events
(`physics/kernel.py`, numba). The scalar reference flies a sample of the same balls in the same run, so
the ratio is measured on one machine at one moment, and the largest differences of their final states
and event times are reported (the target: 1e-9 m and 1e-9 s). The kernel's first call (a compile, or a
load from numba's cache) is timed apart. The batch is also split across the machine's cores (one
process each), which is how a data-collection run would use them.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time

import numpy as np

from spikepingpong.physics import DEFAULT, BallState, EventKind, Status, simulate
from spikepingpong.physics import reference as ref

TARGET_FLIGHTS_PER_S = 20_000  # issue target, on a 2-core machine


def bench_states(n: int, seed: int = 0) -> BallState:
    """n lobbed shots from the opponent's end that bounce once on the robot's half and fly on for 1 s."""
    rng = np.random.default_rng(seed)
    p = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(1.0, 1.3, n), rng.uniform(0.25, 0.45, n)]
    v = np.c_[rng.uniform(-0.4, 0.4, n), rng.uniform(-3.4, -2.8, n), rng.uniform(2.4, 3.0, n)]
    w = np.c_[rng.choice([-1.0, 1.0], n) * rng.uniform(30, 60, n), rng.normal(0, 10, n), rng.normal(0, 10, n)]
    return BallState(p, v, w)


def _fly(args: tuple[int, int, int]) -> float:
    n, seed, part = args
    s = bench_states(n, seed)
    lo, hi = part * n // 2, (part + 1) * n // 2
    chunk = BallState(s.p[lo:hi], s.v[lo:hi], s.w[lo:hi])
    t0 = time.perf_counter()
    simulate(chunk, DEFAULT, 1.0)
    return time.perf_counter() - t0


def run(n: int = 10_000, n_reference: int = 20, seed: int = 0) -> dict:
    """Flights per second: compiled on one core, on all cores, and the scalar reference."""
    state = bench_states(n, seed)
    t0 = time.perf_counter()
    simulate(BallState(state.p[:64], state.v[:64], state.w[:64]), DEFAULT, 0.05)  # compile or cache load
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = simulate(state, DEFAULT, 1.0)
    t_vec = time.perf_counter() - t0
    bounces = out.events.count(EventKind.TABLE, n)
    ok = float(np.mean((bounces == 1) & (out.final.status == Status.FLYING)))

    cores = min(os.cpu_count() or 1, 2)
    t_par = None
    if cores > 1:
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        t0 = time.perf_counter()
        with ctx.Pool(cores) as pool:
            pool.map(_fly, [(n, seed, k) for k in range(2)])
        t_par = time.perf_counter() - t0  # wall time, process start-up included

    t0 = time.perf_counter()
    refs = [ref.simulate(tuple(state.p[i]), tuple(state.v[i]), tuple(state.w[i]), DEFAULT, 1.0)
            for i in range(n_reference)]
    t_ref = (time.perf_counter() - t0) / n_reference
    dp, dt_ev, same_events = 0.0, 0.0, True
    for i, (p, v, _w, status, evs) in enumerate(refs):
        dp = max(dp, float(np.abs(out.final.p[i] - p).max()), float(np.abs(out.final.v[i] - v).max()))
        mine = out.events.ball == i
        same_events &= [e[0] for e in evs] == list(out.events.kind[mine]) and status == out.final.status[i]
        if same_events and len(evs):
            dt_ev = max(dt_ev, float(np.abs(out.events.t[mine] - [e[1] for e in evs]).max()))

    rate_vec = n / t_vec
    rate_par = n / t_par if t_par else None
    return {
        "batch": n,
        "one_second_flights_with_one_bounce": ok,
        "compiled_one_core_flights_per_s": rate_vec,
        "compiled_all_cores_flights_per_s": rate_par,
        "first_call_s": t_first,
        "reference_sample": n_reference,
        "max_state_difference": dp,  # m and m/s, final positions and velocities
        "max_event_time_difference_s": dt_ev,
        "same_events_as_reference": bool(same_events),
        "cores": cores,
        "scalar_reference_flights_per_s": 1.0 / t_ref,
        "speedup_vs_reference": rate_vec * t_ref,
        "target_flights_per_s": TARGET_FLIGHTS_PER_S,
        "meets_target": bool(max(rate_vec, rate_par or 0.0) >= TARGET_FLIGHTS_PER_S),
    }


def rows(result: dict) -> list[tuple[str, str, str]]:
    """(figure, ours, reference or target) rows for the printed table."""
    par = result["compiled_all_cores_flights_per_s"]
    return [
        ("flights/s, compiled, one core", f"{result['compiled_one_core_flights_per_s']:,.0f}",
         f"target {result['target_flights_per_s']:,}"),
        (f"flights/s, compiled, {result['cores']} processes", "-" if par is None else f"{par:,.0f}",
         f"target {result['target_flights_per_s']:,}"),
        ("  the kernel's first call (compile or cache load)", f"{result['first_call_s']:.2f} s", ""),
        (f"largest difference from the reference ({result['reference_sample']} flights)",
         f"{result['max_state_difference']:.1e} m, {result['max_event_time_difference_s']:.1e} s"
         + ("" if result["same_events_as_reference"] else ", OTHER EVENTS"), "target 1e-9 m, 1e-9 s"),
        ("flights/s, scalar reference", f"{result['scalar_reference_flights_per_s']:,.1f}", ""),
        ("speed-up over the reference (one core)", f"{result['speedup_vs_reference']:,.0f}x", ""),
        ("share of 1-s flights with one bounce", f"{100 * result['one_second_flights_with_one_bounce']:.1f} %", ""),
    ]
