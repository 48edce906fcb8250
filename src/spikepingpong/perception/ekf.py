"""An extended Kalman filter on the ball's position, velocity and spin, whose process model is the
physics module's own rollout (bounces included), linearised by batched finite differences.

State x = (p, v, w) (9,), SI units. Measurements are 3-D positions with isotropic noise. A measurement
whose Mahalanobis distance exceeds the 99.9 % chi-square gate (3 dof: 16.27) is rejected as an outlier
(counted; three in a row restart the filter, since the ball is then not where the filter thinks).

A bounce on the table is where the model knows the least: the table's restitution and friction vary with
the table and its wear, and they set the ball's velocity and spin after it (the friction alone moves the
speed along the table by about 0.2 m/s: 12 ms at the hitting plane). So a prediction step that bounces
adds the covariance of those two parameters carried through the bounce (`EkfConfig.bounce_sigma`, the
state's finite-difference sensitivity to each): the filter then believes the first measurements after
the bounce instead of its own idea of the table, and says how unsure its crossing is until then.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from spikepingpong.perception.ema import RESET_GAP, FilterState
from spikepingpong.physics import DEFAULT, BallState, EventKind, PhysicsParams, Status, simulate
from spikepingpong.physics.params import RandomisationRanges
from spikepingpong.physics.sets import SpinPrior

GATE_CHI2_3DOF = 16.27  # 99.9 % quantile of chi-square with 3 degrees of freedom
_FD = np.r_[np.full(3, 1e-5), np.full(3, 1e-4), np.full(3, 1e-2)]  # finite-difference steps per state
_FD_TABLE = 1e-3  # finite-difference step of the table's restitution and friction


def _uniform_sigma(span: tuple[float, float]) -> float:
    return float((span[1] - span[0]) / np.sqrt(12.0))


# the table's restitution and friction, one standard deviation: a uniform draw over the spans of tables
# and their wear (RandomisationRanges, DESIGN §4: e +-0.03, mu +-0.075)
TABLE_SIGMA = (_uniform_sigma(RandomisationRanges().table_restitution),
               _uniform_sigma(RandomisationRanges().table_friction))


@dataclass(frozen=True)
class EkfConfig:
    meas_sigma: float = 0.004  # m, per axis
    accel_noise: float = 0.5  # m/s^2 (unmodelled forces), white
    spin_noise: float = 5.0  # rad/s per sqrt(s)
    init_speed_sigma: float = 1.0  # m/s
    init_spin_sigma: float = 80.0  # rad/s: spin is unknown at first (used when spin_prior is None)
    params: PhysicsParams = DEFAULT
    # The initial spin's prior (mean, covariance); None: zero mean, init_spin_sigma per axis.
    spin_prior: SpinPrior | None = None
    step_s: float = 1e-3  # s, the longest integration step between frames (events are located inside steps)
    # the table's (restitution, friction) standard deviations, added at a bounce; (0, 0): the model's table
    # is taken as exact
    bounce_sigma: tuple[float, float] = TABLE_SIGMA

    def __post_init__(self) -> None:
        sigma = np.asarray(self.bounce_sigma, dtype=object)  # a scalar or a ragged value is refused, not raised on
        if sigma.shape != (2,) or not all(isinstance(s, int | float | np.floating | np.integer)
                                          and np.isfinite(s) and s >= 0 for s in sigma):
            raise ValueError(f"bounce_sigma: expected (restitution, friction) standard deviations >= 0, got "
                             f"{self.bounce_sigma}")


def _fly(x: np.ndarray, dt: float, params: PhysicsParams, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(states (k, 9) after dt s, flying (k,) bool, bounced (k,) bool: met the table on the way)."""
    x = np.atleast_2d(x)
    n = max(1, int(np.ceil(dt / step - 1e-9)))  # whole steps of at most `step` that end exactly at dt
    r = simulate(BallState(x[:, 0:3], x[:, 3:6], x[:, 6:9]), params, dt, dt=dt / n)
    bounced = np.zeros(x.shape[0], bool)
    bounced[r.events.ball[r.events.kind == EventKind.TABLE]] = True
    return np.c_[r.final.p, r.final.v, r.final.w], r.final.status == Status.FLYING, bounced


def propagate(x: np.ndarray, dt: float, params: PhysicsParams, step: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """(states (k, 9) after dt s, flying (k,) bool) of states x (k, 9) under the physics."""
    out, flying, _ = _fly(x, dt, params, step)
    return out, flying


# s: the step the physics predictor's EKF (and the one System 1's controller runs beside its EMA) flies with: within
# 1 um and 1 us of 1 ms steps at the hitting plane, 25x cheaper
PHYSICS_STEP_S = 0.05


def physics_ekf() -> BallEkf:
    """The EKF of the physics predictor, and of the one System 1's controller runs beside its EMA (and training
    runs again on recorded measurements): one configuration for all three."""
    return BallEkf(EkfConfig(step_s=PHYSICS_STEP_S))


class BallEkf:
    def __init__(self, config: EkfConfig | None = None):
        self.config = config or EkfConfig()
        self.accepted = False  # whether the last update took its measurement
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.P = np.eye(9)
        self.t = -np.inf
        self._first: tuple[float, np.ndarray] | None = None
        self.rejected = 0
        self._rejected_in_row = 0

    @property
    def state(self) -> FilterState | None:
        if self.x is None:
            return None
        return FilterState(self.t, self.x[0:3].copy(), self.x[3:6].copy(), self.x[6:9].copy())

    def update(self, t: float, z: np.ndarray) -> FilterState | None:
        """Take a position z (3,) m measured at t (s); `accepted` says whether it was taken (an outlier
        beyond the gate, a frame from the past or a non-finite one is not)."""
        self.accepted = False
        z = np.asarray(z, float)
        if z.shape != (3,) or not np.all(np.isfinite(z)) or not np.isfinite(t):
            return self.state
        cfg = self.config
        if self.x is None:
            if self._first is None or t - self._first[0] > RESET_GAP or t <= self._first[0]:
                self._first = (t, z)
                return None
            t0, z0 = self._first
            v0 = (z - z0) / (t - t0)
            v0[2] += 0.5 * cfg.params.gravity * (t - t0)  # mid-interval velocity, brought to t
            w0 = cfg.spin_prior.mean if cfg.spin_prior is not None else np.zeros(3)
            self.x = np.r_[z, v0, w0]
            s_v = cfg.meas_sigma * np.sqrt(2) / (t - t0) + cfg.init_speed_sigma * 0.1
            self.P = np.diag(np.r_[np.full(3, cfg.meas_sigma**2), np.full(3, s_v**2),
                                   np.full(3, cfg.init_spin_sigma**2)])
            if cfg.spin_prior is not None:
                self.P[6:9, 6:9] = cfg.spin_prior.cov
            self.t = t
            self.accepted = True
            return self.state
        if t <= self.t:
            return self.state  # a frame from the past
        if t - self.t > RESET_GAP:
            self.reset()
            self._first = (t, z)
            return None
        self.predict(t)
        H = np.zeros((3, 9))
        H[:, :3] = np.eye(3)
        S = self.P[:3, :3] + cfg.meas_sigma**2 * np.eye(3)
        y = z - self.x[:3]
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > GATE_CHI2_3DOF:
            self.rejected += 1
            self._rejected_in_row += 1
            if self._rejected_in_row >= 3:
                self.reset()
                self._first = (t, z)
            return self.state
        self._rejected_in_row = 0
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.P = (np.eye(9) - K @ H) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        self.accepted = True
        return self.state

    def predict(self, t: float) -> None:
        """Move the estimate to time t with the physics and its finite-difference Jacobian."""
        assert self.x is not None
        dt = t - self.t
        cfg = self.config
        probes = np.vstack([self.x, self.x + np.diag(_FD)])
        out, _, bounced = _fly(probes, dt, cfg.params, cfg.step_s)
        F = ((out[1:] - out[0]) / _FD[:, None]).T
        q_v = cfg.accel_noise**2 * dt
        q_w = cfg.spin_noise**2 * dt
        Q = np.diag(np.r_[np.full(3, q_v * dt * dt / 3), np.full(3, q_v), np.full(3, q_w)])
        if bounced[0] and any(cfg.bounce_sigma):
            Q = Q + self._bounce_noise(out[0], dt)
        self.x = out[0]
        self.P = F @ self.P @ F.T + Q
        self.t = t

    def _bounce_noise(self, after: np.ndarray, dt: float) -> np.ndarray:
        """(9, 9): the covariance the table's unknown restitution and friction add to a step of dt s that
        bounces (their standard deviations times the state's sensitivity to each, by finite differences)."""
        assert self.x is not None
        cfg, prm = self.config, self.config.params
        G = np.zeros((9, 2))
        for j, (name, sigma) in enumerate(zip(("table_restitution", "table_friction"), cfg.bounce_sigma, strict=True)):
            if sigma <= 0:
                continue
            value = float(getattr(prm, name))
            h = -_FD_TABLE if name == "table_restitution" and value + _FD_TABLE > 1.0 else _FD_TABLE
            moved_prm = (replace(prm, table_restitution=value + h) if name == "table_restitution"
                         else replace(prm, table_friction=value + h))
            moved, _ = propagate(self.x, dt, moved_prm, cfg.step_s)
            G[:, j] = (moved[0] - after) / h * sigma
        return G @ G.T
