"""A "human player" shot source: real ball states right after a hit, from DeepMind's table-tennis data.

The states (``deepmind_ball_states/rallies.json``, CC BY 4.0, google-deepmind/
competitive_robot_table_tennis, ICRA 2025) are given in a frame with its origin at the centre of the
table surface, x across, y along the length and z up, the balls travelling towards -y: our world
frame exactly (DESIGN §2), so the mapping is the identity. Only states hit from the opponent's half
towards the robot (y > 0.3 m, v_y < -1 m/s) are kept.

Two disjoint players for adaptation experiments: split at the median speed of the kept states,
"steady" (the slower half) and "attacker" (the faster half).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spikepingpong.physics import BallState

_FIELDS = ("pos_x", "pos_y", "pos_z", "vel_x", "vel_y", "vel_z", "w_vel_x", "w_vel_y", "w_vel_z")
PLAYERS = ("all", "steady", "attacker")


def default_data_dir() -> Path:
    """Where the shared real data lives: $SPIKEPINGPONG_DATA, else ../shared/data beside the checkout."""
    env = os.environ.get("SPIKEPINGPONG_DATA")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent.parent / "shared" / "data"
        if (parent / "pyproject.toml").exists() and candidate.is_dir():
            return candidate
    return Path.cwd().parent / "shared" / "data"


def load_states(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(ids (N,), states (N, 9): p m, v m/s, w rad/s) from a DeepMind ball-state JSON file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such ball-state file")
    try:
        rows = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{path}: expected a non-empty list of ball states")
    try:
        states = np.array([[float(r[k]) for k in _FIELDS] for r in rows])
        ids = np.array([int(r["id"]) for r in rows])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: a state lacks a field of {('id',) + _FIELDS} ({exc})") from None
    return ids, states


@dataclass
class HumanShots:
    """Real shots towards the robot, drawn with replacement from one player's states."""

    states: np.ndarray  # (M, 9)
    ids: np.ndarray  # (M,)
    player: str

    @classmethod
    def from_file(cls, path: Path | None = None, player: str = "all") -> HumanShots:
        if player not in PLAYERS:
            raise ValueError(f"player: expected one of {PLAYERS}, got {player!r}")
        path = Path(path) if path is not None else default_data_dir() / "deepmind_ball_states" / "rallies.json"
        ids, s = load_states(path)
        keep = np.all(np.isfinite(s), axis=1) & (s[:, 1] > 0.3) & (s[:, 4] < -1.0)
        ids, s = ids[keep], s[keep]
        speed = np.linalg.norm(s[:, 3:6], axis=1)
        median = np.median(speed)
        if player == "steady":
            ids, s = ids[speed <= median], s[speed <= median]
        elif player == "attacker":
            ids, s = ids[speed > median], s[speed > median]
        return cls(states=s, ids=ids, player=player)

    def __len__(self) -> int:
        return int(self.states.shape[0])

    def sample(self, n: int, rng: np.random.Generator) -> tuple[BallState, np.ndarray]:
        """n shots as a BallState, with the ids of the real states they came from."""
        k = rng.integers(len(self), size=n)
        s = self.states[k]
        return BallState(s[:, 0:3], s[:, 3:6], s[:, 6:9]), self.ids[k]
