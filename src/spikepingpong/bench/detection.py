"""`spikepingpong bench detection`: ball detectors on rendered frames.

Two sets of frames, reported apart. `held_out` (seed HELD_OUT_SEED, the headline): frames never used
to choose anything, neither the classical detector's rules nor the learned detector's training (seed
100) or its checkpoint. `tuning` (seed TUNING_SEED): the frames the classical detector's rules (its
opening, its blob-size threshold) were chosen on, so its figure there is not a held-out result.

Each set is 2,000 frames from the D455-like camera with the ball somewhere over the robot's half: motion blur
(0-10 m/s over a 1-8 ms exposure), lighting from 0.6x to 1.3x with an offset, and in a fifth of the
frames 10-50 % of the ball's width hidden behind a grey occluder; plus 500 frames with no ball for false
positives. The truth is the ball centre's projection at mid-exposure. Rates are one core, 640 x 480.
The learned detector is the shipped model (trained on other seeds); torch runs on one thread.
"""

from __future__ import annotations

import time

import numpy as np

from spikepingpong.sim.detection_frames import frames

TARGETS = {"recall": 0.995, "median_px": 0.5, "classical_fps": 300.0, "learned_fps": 150.0}


def _measure(det, n: int, n_empty: int, seed: int) -> dict:
    errors, found, false_pos, images = [], 0, 0, []
    for bgr, truth in frames(n, n_empty, seed):
        d = det(bgr)
        if truth is None:
            false_pos += int(bool(d))
            continue
        if len(images) < 300:
            images.append(bgr)
        if d:
            e = min(np.hypot(x.u - truth[0], x.v - truth[1]) for x in d)
            if e < 5.0:
                found += 1
                errors.append(e)
    t0 = time.perf_counter()
    for img in images:
        det(img)
    fps = len(images) / (time.perf_counter() - t0)
    return {"recall": found / n, "median_px": float(np.median(errors)), "p95_px": float(np.percentile(errors, 95)),
            "fps": fps, "false_positive_frames": false_pos, "empty_frames": n_empty}


TUNING_SEED = 2027  # the frames the classical detector's rules were chosen on
HELD_OUT_SEED = 40_961  # never used to choose or train anything


def run(n: int = 2000, n_empty: int = 500, seed: int = HELD_OUT_SEED, tuning: bool = True) -> dict:
    """The detectors on the held-out frames (`seed`), and, with `tuning`, on the tuning frames too."""
    import torch

    from spikepingpong.perception.detect import ClassicalDetector
    from spikepingpong.perception.learned import LearnedDetector

    if seed == TUNING_SEED:
        raise ValueError(f"seed {TUNING_SEED} is the tuning set: not a held-out result")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        learned = _measure(LearnedDetector(), n, n_empty, seed)
    finally:
        torch.set_num_threads(threads)
    out = {"classical": _measure(ClassicalDetector(), n, n_empty, seed), "learned": learned, "frames": n,
           "seed": seed, "set": "held_out", "targets": TARGETS}
    if tuning:
        out["tuning"] = {"seed": TUNING_SEED, "classical": _measure(ClassicalDetector(), n, n_empty, TUNING_SEED)}
    return out


def rows(r: dict) -> list[tuple[str, str, str]]:
    out = []
    for name, fps_target in (("classical", 300), ("learned", 150)):
        c = r[name]
        out += [(f"{name}: recall (held out)", f"{100 * c['recall']:.2f} % of {r['frames']}", "target >= 99.5 %"),
                (f"{name}: median centre error", f"{c['median_px']:.3f} px (p95 {c['p95_px']:.2f})",
                 "target <= 0.5 px"),
                (f"{name}: rate, one core, 640 x 480", f"{c['fps']:.0f} fps", f"target >= {fps_target} fps"),
                (f"{name}: false positives", f"{c['false_positive_frames']} of {c['empty_frames']} empty frames", "")]
    if "tuning" in r:
        c = r["tuning"]["classical"]
        out.append(("classical: recall on its tuning frames (not held out)", f"{100 * c['recall']:.2f} %", ""))
    return out
