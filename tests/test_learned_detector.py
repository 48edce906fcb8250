"""The learned detector: the shipped weights find rendered balls; training runs end to end."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from spikepingpong.perception.learned import LearnedDetector  # noqa: E402
from spikepingpong.sim.detection_frames import frames  # noqa: E402
from spikepingpong.training.detector import train  # noqa: E402


def test_shipped_model_finds_unseen_balls_and_nothing_in_empty_frames():
    det = LearnedDetector()
    errors, false_pos, missed = [], 0, 0
    for bgr, truth in frames(40, 10, seed=909):
        found = det(bgr)
        if truth is None:
            false_pos += bool(found)
            continue
        if not found:  # a small ball (2.8 m away, ~2.7 px radius) half hidden can be lost
            missed += 1
            continue
        errors.append(np.hypot(found[0].u - truth[0], found[0].v - truth[1]))
    assert missed <= 2, f"{missed} of 40 balls missed"
    assert false_pos == 0
    assert np.median(errors) < 0.5


def test_bad_input_and_missing_weights(tmp_path):
    with pytest.raises(ValueError, match="BGR"):
        LearnedDetector()(np.zeros((8, 8), np.uint8))
    with pytest.raises(FileNotFoundError, match="train"):
        LearnedDetector(tmp_path / "none.pt")


@pytest.mark.slow
def test_training_runs_and_writes_weights(tmp_path):
    out = tmp_path / "det.pt"
    r = train(out, n_frames=60, epochs=1, reweight_epochs=1, seed=3)
    assert out.stat().st_size > 1000 and r["crops"] == 75
    LearnedDetector(out)(next(frames(1, 0, seed=4))[0])  # the written weights load and run
