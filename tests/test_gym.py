"""The Gymnasium environment SpikePingpong/Return-v0: the API contract, seeding, the stroke it plays, the
reward and the options."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import spikepingpong.gym as spg
from spikepingpong import constants as C
from spikepingpong.physics.params import DEFAULT, RandomisationRanges

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def env():
    e = gym.make(spg.ENV_ID, camera="model")
    yield e
    e.close()


def test_registered_and_passes_gymnasiums_checker(env):
    assert spg.ENV_ID in gym.registry
    check_env(env.unwrapped, skip_render_check=True)


def test_reset_is_seeded_and_observes_the_decision_point(env):
    obs1, info1 = env.reset(seed=5)
    obs2, info2 = env.reset(seed=5)
    obs3, _ = env.reset(seed=6)
    assert env.observation_space.contains(obs1)
    for k in obs1:
        np.testing.assert_array_equal(obs1[k], obs2[k])
    assert info1["shot"] == info2["shot"] and info1["target"] == info2["target"]
    assert any(not np.array_equal(obs1[k], obs3[k]) for k in obs1)
    ctx = info1["context"]  # the observation is the StrokeContext the controller asked about
    np.testing.assert_allclose(obs1["ball_positions"], ctx.positions, atol=1e-6)
    np.testing.assert_allclose(obs1["hit_point"], ctx.hit_point, atol=1e-6)
    np.testing.assert_allclose(obs1["hit_time"][0], ctx.hit_time - ctx.t, atol=1e-6)
    assert obs1["ball_mask"].sum() == ctx.count >= 4  # the controller plans from 4 filtered frames
    assert ctx.hit_point[1] == pytest.approx(-C.HALF_LENGTH - 0.2, abs=0.1)  # near the hitting plane
    goal = sorted(C.TARGETS).index(info1["target"])
    assert obs1["goal_region"].tolist() == [int(i == goal) for i in range(4)]
    np.testing.assert_allclose(obs1["goal_xy"], C.TARGETS[info1["target"]], atol=1e-6)


def test_step_plays_the_action_and_rewards_the_landing(env):
    obs, info = env.reset(seed=11, options={"target": "C"})
    assert info["target"] == "C"
    action = np.array([12.0, 63.0, -5.0], np.float32)
    obs, reward, terminated, truncated, info = env.step(action)
    assert terminated and not truncated
    # the controller swung the stroke it was given, at the decision point reset observed
    np.testing.assert_allclose(env.unwrapped._runner.controller.stroke, action, atol=1e-6)
    if info["distance_m"] is not None:
        assert reward == pytest.approx(-info["distance_m"])
        assert info["is_success"] == (info["distance_m"] <= 0.30)
    else:
        assert reward == -spg.MISS_PENALTY_M and not info["is_success"]
    with pytest.raises(RuntimeError, match="reset"):  # one stroke per episode
        env.step(action)


def test_bad_actions_and_options_are_refused(env):
    env.reset(seed=3)
    with pytest.raises(ValueError, match="3 finite angles"):
        env.step([np.nan, 60.0, 0.0])
    with pytest.raises(ValueError, match="3 finite angles"):
        env.step([15.0, 60.0])
    with pytest.raises(ValueError, match="target"):
        env.reset(seed=3, options={"target": "E"})
    with pytest.raises(ValueError, match="success_radius_m"):
        spg.ReturnEnv(success_radius_m=0.0)


def test_out_of_range_actions_are_clipped_to_the_action_space(env):
    env.reset(seed=4)
    env.step([90.0, 0.0, -90.0])
    np.testing.assert_allclose(env.unwrapped._runner.controller.stroke, [25.0, 50.0, -20.0])


def test_physics_randomisation_is_an_option():
    fixed = spg.ReturnEnv(randomise_physics=False, success_radius_m=2.0, miss_penalty_m=5.0)
    try:
        fixed.reset(seed=2)
        _, reward, _, _, info = fixed.step(fixed.action_space.sample())
        assert info["physics"] == RandomisationRanges().drawn(DEFAULT)
        # a 2 m radius counts every landing on the opponent's half; a miss costs the given penalty
        assert info["is_success"] == (info["distance_m"] is not None)
        assert reward == (-info["distance_m"] if info["distance_m"] is not None else -5.0)
    finally:
        fixed.close()
    rand = spg.ReturnEnv(randomise_physics=True)
    try:
        rand.reset(seed=2)
        info = rand.step(rand.action_space.sample())[4]
        assert info["physics"] != RandomisationRanges().drawn(DEFAULT)
    finally:
        rand.close()


def test_the_example_compares_random_and_impact(capsys):
    path = Path(__file__).resolve().parents[1] / "examples" / "gym_random_vs_impact.py"
    spec = importlib.util.spec_from_file_location("gym_example", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gym_example"] = mod
    spec.loader.exec_module(mod)
    rows = mod.main(["--episodes", "2", "--seed", "1"])
    assert [r["policy"] for r in rows] == ["random", "impact"]
    assert all(0.0 <= r["success_rate"] <= 1.0 and r["episodes"] == 2 for r in rows)
    assert sum(rows[0]["outcomes"].values()) == 2
    assert "success (30 cm)" in capsys.readouterr().out
