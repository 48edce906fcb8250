"""`spikepingpong bench collect`: data-collection throughput on one worker, against the paper's datasets.

Episodes are recorded exactly as `collect` records them (the whole simulated loop with rendered 60 Hz
frames, each episode's files written into a dataset), in this process: IMPACT's random-perturbation
demonstrations without the spike window, System 2's contacts with it (the spike sensor's window around
the contact, its `.dat` file and the measured offset, the label; more episodes, for the label yield:
`EPISODES`). Each run's set-up (the calibrated
camera, the controller and its models) and a warm-up episode (which also compiles the kernels, or loads
them from numba's cache: seconds; with the spike window, until one contact is measured) are timed apart
from the episodes that set the rate. The projection
is the time to collect the paper's 2,000 demonstrations and 1,000 labelled contacts on one worker at
these rates (a contact is an episode whose spike window was measured), against the issue's 15-minute
target, for the rendered camera and for the camera model (`--camera model`, which `bench camera-model`
judges against the rendered path).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

from spikepingpong.runtime.session import SessionConfig, SessionRunner, make_recorder, run_session

PAPER_DEMONSTRATIONS = 2000  # IMPACT's random-perturbation demonstrations in the paper
PAPER_CONTACTS = 1000  # System 2's spike-labelled contacts in the paper
TARGET_S = 15 * 60.0


_clock = time.perf_counter  # (a name of its own, so that a test can move this bench's clock alone)
WARM_UP_SHOTS = 3  # at most, for a run with the spike window: until one contact's window has been measured


def _rate(episodes: int, seed: int, spike: bool, stroke: str, root: Path, camera: str) -> dict:
    cfg = SessionConfig(shots=episodes, seed=seed, spike=spike, measure_spikes=spike, stroke=stroke, camera=camera)
    # first a warm-up of its own (shot indices from `episodes` on, which the timed run does not play, into a
    # dataset of its own): it carries the kernels' compilation or cache loads, the spike measurement's
    # included (until one contact is measured), so that what follows runs warm
    warm = 0
    t0 = _clock()
    while warm < (WARM_UP_SHOTS if spike else 1):
        res = run_session(replace(cfg, shots=1, first=episodes + warm), recorder=make_recorder(
            root.with_name(root.name + "-first"), cfg.scenario, seed, policy=stroke))
        warm += 1
        if not spike or res.summary["spike_labels"]["measured"] > 0:
            break
    first_wall = _clock() - t0
    t0 = _clock()
    SessionRunner(cfg).close()  # the set-up alone, warm (each run repeats it: it is subtracted)
    setup = _clock() - t0
    t0 = _clock()
    res = run_session(cfg, recorder=make_recorder(root, cfg.scenario, seed, policy=stroke))
    wall = _clock() - t0
    per = max(wall - setup, 1e-9) / episodes
    labels = res.summary["spike_labels"]["measured"] if spike else 0
    # first_episode_extra_s: the warm-up's cost beyond its warm set-ups and episodes (the compilation and cache
    # loads, and the cold set-up's extra)
    return {"episodes": episodes, "setup_s": setup, "warm_up_episodes": warm,
            "first_episode_extra_s": max(first_wall - warm * (setup + per), 0.0), "wall_s": wall, "episode_s": per,
            "episodes_per_s": 1.0 / per, "spike_labels": labels, "label_yield": labels / episodes}


# episodes timed per camera path: (demonstrations, contacts). The label yield (System 1's hit rate, about 3 in 4)
# and a contact episode's cost (a hit costs the spike window's measurement, a miss does not) go together, so both
# come from one sample, large enough to say how many episodes 1,000 labels take: on 24 contacts the yield read
# 0.875 where 200 read 0.755. The camera model, the data path, is timed on 120; the rendered path on 24.
EPISODES = {"rendered": (8, 24), "model": (24, 120)}


def _camera(episodes: tuple[int, int], seed: int, camera: str, root: Path) -> dict:
    demos = _rate(episodes[0], seed, False, "random", root / f"{camera}-demos", camera)
    contacts = _rate(episodes[1], seed + 1, True, "fixed", root / f"{camera}-contacts", camera)
    yield_ = contacts["label_yield"]
    need = PAPER_CONTACTS / yield_ if yield_ > 0 else None  # episodes to run for 1,000 labels
    projected = PAPER_DEMONSTRATIONS * demos["episode_s"] + (need * contacts["episode_s"] if need else float("inf"))
    return {"demonstrations_no_spike": demos, "contacts_with_spike": contacts, "episodes_for_1000_labels": need,
            "projected_paper_data_s": projected, "meets_target": bool(projected <= TARGET_S)}


def run(episodes: dict[str, tuple[int, int]] | None = None, seed: int = 20_000) -> dict:
    """Per camera path: episodes per second without and with the spike window, and the projected time for
    the paper's data on one worker. `episodes`: (demonstrations, contacts) per camera (default EPISODES)."""
    counts = {**EPISODES, **(episodes or {})}
    with tempfile.TemporaryDirectory(prefix="bench-collect-") as tmp:
        out = {cam: _camera(counts[cam], seed, cam, Path(tmp)) for cam in ("rendered", "model")}
    return {"workers": 1, "target_s": TARGET_S, **out}


def rows(result: dict) -> list[tuple[str, str, str]]:
    out = []
    for cam in ("rendered", "model"):
        r = result[cam]
        d, c = r["demonstrations_no_spike"], r["contacts_with_spike"]
        need = r["episodes_for_1000_labels"]
        out += [
            (f"{cam} camera: episodes/s, no spike window (IMPACT)",
             f"{d['episodes_per_s']:.2f} ({d['episode_s']:.2f} s each)",
             f"first episode {d['first_episode_extra_s']:.1f} s more (kernels compiled or loaded)"),
            (f"{cam} camera: episodes/s, with the spike window (System 2)",
             f"{c['episodes_per_s']:.2f} ({c['episode_s']:.2f} s each)",
             f"{c['label_yield']:.2f} labels an episode ({c['spike_labels']} of {c['episodes']}); first episode "
             f"{c['first_episode_extra_s']:.1f} s more"),
            (f"{cam} camera: 2,000 demonstrations + 1,000 labels, one worker",
             f"{r['projected_paper_data_s'] / 60:.0f} min" + ("" if need is None else f" ({need:.0f} contact runs)"),
             f"target {result['target_s'] / 60:.0f} min"),
        ]
    return out
