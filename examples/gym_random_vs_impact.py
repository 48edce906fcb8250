"""SpikePingpong/Return-v0 with Gymnasium: a random stroke's success rate beside IMPACT's. Trains nothing.

    python examples/gym_random_vs_impact.py --episodes 50

Both policies see the same shots (the same reset seeds): the random one samples the action space (the
random-perturbation range IMPACT's demonstrations were drawn from), IMPACT (the shipped model) answers
the StrokeContext that `reset` hands over in `info["context"]`. The environment's world seed is one that
no shipped model was trained on.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import spikepingpong.gym  # noqa: F401 - registers SpikePingpong/Return-v0

WORLD_SEED = 9300  # the environment's session seed: not a training seed of any shipped model


def run(policy: str, episodes: int, seed: int, camera: str) -> dict:
    from spikepingpong.perception.impact import load_policy, shipped_training_seeds

    if WORLD_SEED in shipped_training_seeds():
        raise SystemExit(f"world seed {WORLD_SEED} trained a shipped model; choose another")
    env = gym.make("SpikePingpong/Return-v0", camera=camera, session_seed=WORLD_SEED)
    env.action_space.seed(seed)
    impact = load_policy("impact", "system1") if policy == "impact" else None
    wins, distances, outcomes = 0, [], {}
    try:
        for ep in range(episodes):
            obs, info = env.reset(seed=seed + ep)
            action = env.action_space.sample() if impact is None else impact(info["context"])[:3]
            obs, reward, terminated, truncated, info = env.step(action)
            wins += info["is_success"]
            outcomes[info["outcome"]] = outcomes.get(info["outcome"], 0) + 1
            if info["distance_m"] is not None:
                distances.append(info["distance_m"])
    finally:
        env.close()
    return {"policy": policy, "episodes": episodes, "success_rate": wins / episodes,
            "median_distance_m": float(np.median(distances)) if distances else None, "outcomes": outcomes}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=40, help="episodes per policy (default 40)")
    p.add_argument("--seed", type=int, default=0, help="the first reset seed (default 0)")
    p.add_argument("--camera", choices=["model", "rendered"], default="model", help="the camera path (default model)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes: expected at least 1")
    rows = []
    for policy in ("random", "impact"):
        t0 = time.perf_counter()
        row = run(policy, args.episodes, args.seed, args.camera)
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
    print(f"{'policy':8s} {'success (30 cm)':>16s} {'median distance':>16s}  outcomes")
    for r in rows:
        med = "-" if r["median_distance_m"] is None else f"{100 * r['median_distance_m']:.1f} cm"
        print(f"{r['policy']:8s} {100 * r['success_rate']:15.1f}% {med:>16s}  {r['outcomes']}")
    return rows


if __name__ == "__main__":
    main()
