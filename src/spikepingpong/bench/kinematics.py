"""`spikepingpong bench kinematics`: IK for one pose and for a batch, and planning one strike."""

from __future__ import annotations

import time

import numpy as np

from spikepingpong.control.ik import ik_all, ik_all_batch
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, fk_tool0
from spikepingpong.control.strike import READY_Q, StrikeInfeasible, plan_strike

TARGETS = {"ik_single_us": 60.0, "ik_batch_1000_ms": 5.0, "plan_strike_ms": 1.0}


def _best(fn, repeats: int, inner: int) -> float:
    """Best-of-`repeats` mean time (s) of `inner` calls: the least disturbed figure on a shared machine."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - t0) / inner)
    return best


def run(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    qs = rng.uniform(Q_MIN, Q_MAX, (1000, 6))
    poses = np.array([fk_tool0(q) for q in qs])
    single = _best(lambda: ik_all(poses[0]), 5, 400)
    batch = _best(lambda: ik_all_batch(poses), 5, 5)
    hits = [np.array([x, -1.57, z]) for x in (-0.2, 0.0, 0.2) for z in (0.1, 0.2)]
    k = [0]

    def plan() -> None:
        k[0] += 1
        try:
            plan_strike(hits[k[0] % len(hits)], 0.4, t_now=0.0, q_now=READY_Q)
        except StrikeInfeasible:
            pass

    strike = _best(plan, 5, 30)
    return {"ik_single_us": single * 1e6, "ik_batch_1000_ms": batch * 1e3, "plan_strike_ms": strike * 1e3,
            "targets": TARGETS}


def rows(r: dict) -> list[tuple[str, str, str]]:
    t = r["targets"]
    return [("IK, all 8 solutions, one pose", f"{r['ik_single_us']:.1f} us",
             f"target <= {t['ik_single_us']:.0f} us"),
            ("IK, batch of 1,000 poses", f"{r['ik_batch_1000_ms']:.2f} ms",
             f"target <= {t['ik_batch_1000_ms']:.0f} ms"),
            ("planning one strike (IK + 2 ruckig)", f"{r['plan_strike_ms']:.2f} ms",
             f"target <= {t['plan_strike_ms']:.0f} ms")]
