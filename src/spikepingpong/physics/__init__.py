"""Ball physics: pure functions, vectorised over N balls (DESIGN §3-4)."""

from spikepingpong.physics.contact import PaddleState, RacketResult, racket_contact, table_bounce
from spikepingpong.physics.events import EventKind
from spikepingpong.physics.flight import acceleration, rk4_step
from spikepingpong.physics.params import (
    DEFAULT,
    PAPER_SYSTEM1,
    PARAM_SETS,
    PhysicsParams,
    RandomisationRanges,
    get_params,
)
from spikepingpong.physics.rollout import DT, BallState, Events, Rollout, Status, simulate, step

__all__ = [
    "DEFAULT", "DT", "PAPER_SYSTEM1", "PARAM_SETS", "BallState", "EventKind", "Events", "PaddleState",
    "PhysicsParams", "RacketResult", "RandomisationRanges", "Rollout", "Status", "acceleration",
    "get_params", "racket_contact", "rk4_step", "simulate", "step", "table_bounce",
]
