"""A landing camera like the RealSense L515 over the opponent's half: where a returned ball first
bounces there, with noise, after a latency. It reads the physics' bounce events (the truth) and reports
only what such a camera would: a noisy point, or nothing when the ball never lands on that half."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spikepingpong.physics import EventKind, Events


@dataclass(frozen=True)
class LandingReport:
    t_bounce: float  # s, when the bounce happened
    t_arrival: float  # s, when the report arrives
    xy: np.ndarray  # (2,) m on the table


@dataclass
class LandingCamera:
    sigma_m: float = 0.005  # m per axis (an L515 at ~1.5 m resolves a few mm)
    latency_s: float = 0.050
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def observe(self, events: Events, ball: int = 0, after_t: float = -np.inf) -> LandingReport | None:
        """The first table bounce of `ball` on the opponent's half (y > 0) after `after_t`, if any."""
        tb = events.of(EventKind.TABLE)
        sel = (tb.ball == ball) & (tb.t > after_t)
        for t, p in sorted(zip(tb.t[sel], tb.p[sel], strict=True), key=lambda e: e[0]):
            if p[1] > 0:  # the first bounce after the return; on the robot's half it is a fault
                xy = p[:2] + self.rng.normal(0.0, self.sigma_m, 2)
                return LandingReport(float(t), float(t) + self.latency_s, xy)
            return None
        return None


