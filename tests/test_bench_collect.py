"""`bench collect`: the rate is the steady one; the first episode's kernel compilation is timed apart."""

from __future__ import annotations

import time

import pytest

from spikepingpong.bench import collect
from spikepingpong.data.dataset import EpisodeDataset
from spikepingpong.runtime.session import SessionRunner


@pytest.mark.slow
def test_the_first_episodes_compilation_is_timed_apart_from_the_rate(tmp_path, monkeypatch):
    original = SessionRunner.run_shot
    calls, late = [], [0.0]

    def run_shot(self, i, targets=None):
        if not calls:  # what compiling the kernels costs the first episode of a process, made 100 s on the clock
            late[0] += 100.0
        calls.append(i)
        return original(self, i, targets)

    monkeypatch.setattr(SessionRunner, "run_shot", run_shot)
    monkeypatch.setattr(collect, "_clock", lambda: time.perf_counter() + late[0])
    r = collect._rate(2, 20_500, False, "random", tmp_path / "demos", "model")
    assert calls == [2, 0, 1]  # the warm-up is a shot the timed run does not play
    assert r["warm_up_episodes"] == 1
    assert r["first_episode_extra_s"] > 95.0  # the 100 s, give or take how much one episode differs from the next
    assert r["episode_s"] < 10.0  # a camera-model episode takes under a second; with the 100 s, 50 s or more
    assert r["episodes_per_s"] == 1.0 / r["episode_s"]
    assert len(EpisodeDataset(tmp_path / "demos")) == 2  # the timed run's dataset holds its own two alone
    assert len(EpisodeDataset(tmp_path / "demos-first")) == 1
