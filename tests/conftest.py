"""Shared test helpers: where the real data lives, and a skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # as the Makefile: off-screen rendering, picked when mujoco is imported

import pytest

from spikepingpong.sim.human import default_data_dir

DATA = default_data_dir()


def need_data(*parts: str) -> Path:
    """The path of a shared data file, or skip the test with a clear message when it is absent."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data not found at {path} (set SPIKEPINGPONG_DATA to the data folder)")
    return path
