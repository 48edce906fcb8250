"""Per-shot outcomes and the run's metrics: hit rate, contact offset, return rate, success within
30 / 20 / 10 cm of the target (DESIGN §3), and the failure breakdown, overall and per target region.

A shot's outcome, in the order it is decided:
- `serve_fault`: the incoming ball never reached the hitting plane (the launcher served it into the
  net or off the table) and nothing touched it: not the robot's shot. Serve faults are counted but
  left out of every rate, whose denominators are the valid shots;
- `unreachable_or_late`: the controller never had a feasible strike (outside the workspace, or no
  motion reaches the point in the time left);
- `missed_paddle`: a strike was planned but the ball did not meet the blade;
- `net`: the return hit the net;
- `off_table`: the return's first landing was not on the table (floor, out of bounds, or still
  flying when the episode ended);
- `own_half`: it first bounced on the robot's own half (a fault);
- `wrong_quadrant`: it landed on the opponent's half in another region than the target;
- `outside_circle`: the right region, farther than 30 cm from the target;
- `success`: within 30 cm (and counted within 20 and 10 cm when it is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C
from spikepingpong.physics import EventKind, Events
from spikepingpong.physics.events import DECISIVE

FAILURES = ("unreachable_or_late", "missed_paddle", "net", "off_table", "own_half", "wrong_quadrant",
            "outside_circle")


@dataclass(frozen=True)
class ShotOutcome:
    target: str
    planned: bool
    hit: bool
    contact_offset_mm: np.ndarray | None  # (2,) lateral, vertical on the paddle face
    landing_xy: np.ndarray | None  # the return's first bounce on the table, if any
    returned: bool  # first bounce on the opponent's half, over the net
    distance_m: float | None  # from the landing to the target's centre
    outcome: str  # one of FAILURES or "success"

    def success(self, radius: float) -> bool:
        # every success circle (<= 30 cm) lies inside its quadrant, so the distance decides alone
        return self.returned and self.distance_m is not None and self.distance_m <= radius


def classify(target: str, planned: bool, t_contact: float | None, offset_mm: np.ndarray | None,
             events: Events, served: bool = True) -> ShotOutcome:
    """One shot's outcome from the truth: whether and when the paddle met the ball, the ball's events,
    and whether the serve was valid (the incoming ball reaches the hitting plane when nothing is in
    its way)."""
    if target not in C.TARGETS:
        raise ValueError(f"target: expected one of {sorted(C.TARGETS)}, got {target!r}")
    if t_contact is None and not served:
        return ShotOutcome(target, planned, False, None, None, False, None, "serve_fault")
    if t_contact is None:
        return ShotOutcome(target, planned, False, None, None, False, None,
                           "missed_paddle" if planned else "unreachable_or_late")
    first = events.first_after(t_contact + 1e-9, DECISIVE)
    off = None if offset_mm is None else np.asarray(offset_mm, float)
    if first is None or events.kind[first] in (EventKind.FLOOR, EventKind.OUT):
        return ShotOutcome(target, planned, True, off, None, False, None, "off_table")
    if events.kind[first] == EventKind.NET:
        return ShotOutcome(target, planned, True, off, None, False, None, "net")
    xy = events.p[first, :2].copy()
    if xy[1] <= 0:
        return ShotOutcome(target, planned, True, off, xy, False, None, "own_half")
    d = C.distance_to_target(float(xy[0]), float(xy[1]), target)
    region = C.region_of(float(xy[0]), float(xy[1]))
    if region != target:
        outcome = "wrong_quadrant"
    elif d > C.SUCCESS_RADII[0]:
        outcome = "outside_circle"
    else:
        outcome = "success"
    return ShotOutcome(target, planned, True, off, xy, True, d, outcome)


def _rate(k: int, n: int) -> float | None:
    return k / n if n else None


def summarise(outcomes: list[ShotOutcome]) -> dict:
    """The run's metrics; rates are fractions of the valid shots (serve faults left out), the contact
    offset is over the hits."""
    faults = sum(o.outcome == "serve_fault" for o in outcomes)
    outcomes = [o for o in outcomes if o.outcome != "serve_fault"]
    n = len(outcomes)
    hits = [o for o in outcomes if o.hit]
    offs = np.array([o.contact_offset_mm for o in hits if o.contact_offset_mm is not None]).reshape(-1, 2)
    out: dict = {
        "shots": n + faults,
        "valid_shots": n,
        "serve_faults": faults,
        "hit_rate": _rate(len(hits), n),
        "return_rate": _rate(sum(o.returned for o in outcomes), n),
        "contact_mae_mm": float(np.linalg.norm(offs, axis=1).mean()) if len(offs) else None,
        "contact_offset_mm": {
            "mae_lateral": float(np.abs(offs[:, 0]).mean()) if len(offs) else None,
            "mae_vertical": float(np.abs(offs[:, 1]).mean()) if len(offs) else None,
            "rmse_lateral": float(np.sqrt((offs[:, 0] ** 2).mean())) if len(offs) else None,
            "rmse_vertical": float(np.sqrt((offs[:, 1] ** 2).mean())) if len(offs) else None,
            "mean_lateral": float(offs[:, 0].mean()) if len(offs) else None,
            "mean_vertical": float(offs[:, 1].mean()) if len(offs) else None,
        },
    }
    for r in C.SUCCESS_RADII:
        out[f"success_{int(round(r * 100))}cm"] = _rate(sum(o.success(r) for o in outcomes), n)
    out["failures"] = {f: sum(o.outcome == f for o in outcomes) for f in FAILURES}
    out["successes"] = sum(o.outcome == "success" for o in outcomes)
    return out


def by_region(outcomes: list[ShotOutcome]) -> dict[str, dict]:
    """summarise() for each target region that was aimed at."""
    return {t: summarise([o for o in outcomes if o.target == t]) for t in C.TARGET_NAMES
            if any(o.target == t for o in outcomes)}
