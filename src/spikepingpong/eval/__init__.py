"""Evaluation: recorded trajectories and validating the physics on them."""

from spikepingpong.eval.trajectories import Throw, TrajectoryError, load_throws, to_world
from spikepingpong.eval.validate import fit_initial_states, plane_errors, validate

__all__ = ["Throw", "TrajectoryError", "fit_initial_states", "load_throws", "plane_errors", "to_world", "validate"]
