"""`bench collect`: the rate is the steady one; the first episode's kernel compilation is timed apart."""

from __future__ import annotations

import time

from spikepingpong.bench import collect
from spikepingpong.data.dataset import EpisodeDataset
from spikepingpong.runtime.session import SessionRunner


def test_the_first_episodes_compilation_is_timed_apart_from_the_rate(tmp_path, monkeypatch):
    original = SessionRunner.run_shot
    calls = []

    def run_shot(self, i, targets=None):
        if not calls:  # what compiling the kernels costs the first episode of a process, made large
            time.sleep(3.0)
        calls.append(i)
        return original(self, i, targets)

    monkeypatch.setattr(SessionRunner, "run_shot", run_shot)
    r = collect._rate(2, 20_500, False, "random", tmp_path / "demos", "model")
    assert calls == [2, 0, 1]  # the first episode is a shot the timed run does not play
    assert r["first_episode_s"] >= 2.9
    assert r["episode_s"] < 1.2  # a camera-model episode is a few tenths of a second; with the 3 s, 1.5 s or more
    assert r["episodes_per_s"] == 1.0 / r["episode_s"]
    assert len(EpisodeDataset(tmp_path / "demos")) == 2  # the timed run's dataset holds its own two
