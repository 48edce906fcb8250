"""Events inside a step: the surfaces a ball's path can cross, and the kinds of event.

Every surface is a plane g(s) = a . p(s) - b - beta s (beta: the plane's own speed along a), positive
on the side the ball comes from. A step from (P0, V0) to (P1, V1) over h seconds crosses it when
g0 > 0 >= g1; the crossing is the root of g on the step's cubic Hermite interpolant (positions and
velocities at both ends), whose position error is O(h^4 |p''''|): ~1e-13 m at 1 ms. The root is found
by safeguarded Newton from the secant guess, kept inside the shrinking bracket: over 1 ms the cubic is
nearly linear, the guess is off by ~1e-3 of the step and each iteration maps an error e to ~3e-3 e^2
(|g''| h / 2|g'|), so two iterations reach 1e-19. The compiled rollout (`kernel.py`) does this ball by
ball; the scalar reference (`reference.py`) finds the same crossings its own way.
"""

from __future__ import annotations

from enum import IntEnum

BOUNDS = (3.0, 4.0, 4.0)  # m: |x|, |y| and z beyond which a ball has left the play area


class EventKind(IntEnum):
    TABLE = 1
    NET = 2
    FLOOR = 3
    OUT = 4
    RACKET = 5
    PLANE = 6


# the events that decide a return: the first of them after the contact is its outcome (eval.metrics.classify)
DECISIVE = (EventKind.TABLE, EventKind.NET, EventKind.FLOOR, EventKind.OUT)
