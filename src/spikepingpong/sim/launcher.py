"""A ball launcher like the paper's PONGBOT NOVA.

Settings (as on the machine's panel): spin (topspin or backspin), landing point -2..+2 (across the
robot's half, left to right as the robot sees it) and speed level 1..3 (faster balls land deeper).
Each shot is randomised around its setting: the wheels' speed, the head's aim and the spin wander.

The launcher is calibrated once per position against the nominal physics (`DEFAULT`): for every
setting it finds the launch elevation whose first bounce lands on the setting's point, like a
machine tuned on a real table. The episode's own randomised physics then moves the real bounce.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from spikepingpong import constants as C
from spikepingpong.physics import DEFAULT, BallState, EventKind, Status, simulate

SPINS = ("topspin", "backspin")
LANDINGS = (-2, -1, 0, 1, 2)
SPEEDS = (1, 2, 3)

# Nominal behaviour of each setting (PONGBOT NOVA-like; speeds and spins of club-level serves):
LANDING_STEP_X = 0.10  # m across the robot's half per landing step (-0.20 ... +0.20 m): the arm's reach
SPEED_MPS = {1: 6.0, 2: 7.0, 3: 8.0}  # m/s, launch speed per level
DEPTH_Y = {1: -0.45, 2: -0.62, 3: -0.80}  # m, nominal first-bounce y on the robot's half per level
# Nominal spin magnitude (about 525 rpm): the median |w| of real rally balls (DeepMind ball states, CC BY
# 4.0: median 55, p95 104 rad/s). Real launchers span this and more: the MPI launcher's topspin setting
# gives about 135 rad/s (identified from its throws, physics/sets/mpi-identified.json).
SPIN_RADPS = 55.0


@dataclass(frozen=True)
class LauncherConfig:
    """Where the launcher stands and how much each shot wanders around its setting.

    position: (x, y, z) m of the ball's exit point in the world frame; the default stands 0.25 m
    behind the opponent's end line, 0.35 m above the table. The out-of-distribution experiments
    move it across (x = -0.5 or +0.5 m).
    """

    position: tuple[float, float, float] = (0.0, C.HALF_LENGTH + 0.25, 0.35)
    speed_sigma: float = 0.03  # relative (3 %)
    aim_sigma_rad: float = 0.012  # rad in azimuth and elevation (about 3 cm at the bounce)
    spin_sigma: float = 0.25  # relative: shots at one setting spread like real ones (5-95 %: 33-78 rad/s)
    spin_axis_sigma_rad: float = 0.15  # rad: the spin axis tilts a little off pure top/back spin

    def __post_init__(self) -> None:
        x, y, z = self.position
        if not all(math.isfinite(c) for c in self.position):
            raise ValueError(f"position: expected finite (x, y, z) m, got {self.position}")
        if not (y > C.HALF_LENGTH - 0.2 and z > 0):
            raise ValueError(f"position: expected the opponent's end (y > {C.HALF_LENGTH - 0.2:.2f} m) above "
                             f"the table (z > 0), got {self.position}")
        for name in ("speed_sigma", "aim_sigma_rad", "spin_sigma", "spin_axis_sigma_rad"):
            if not (getattr(self, name) >= 0):
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Shot:
    """One launched ball: the setting it was fired with and its initial state (m, m/s, rad/s)."""

    spin: str
    landing: int
    speed: int
    p: np.ndarray
    v: np.ndarray
    w: np.ndarray


def _spin_vector(spin: str, azimuth: float) -> np.ndarray:
    # Topspin for a ball travelling along d turns its top forward: w = s (z x d) with s > 0
    # (for d = -y this is +x, as in the DeepMind states where 83 % of rally balls have w_x > 0).
    d = np.array([math.sin(azimuth), -math.cos(azimuth), 0.0])
    axis = np.cross([0.0, 0.0, 1.0], d)
    return (SPIN_RADPS if spin == "topspin" else -SPIN_RADPS) * axis


def _settings() -> list[tuple[str, int, int]]:
    return [(s, land, sp) for s in SPINS for land in LANDINGS for sp in SPEEDS]


@lru_cache(maxsize=16)
def calibrate(position: tuple[float, float, float]) -> dict[tuple[str, int, int], tuple[float, float]]:
    """(azimuth, elevation) rad for every setting, so its nominal shot bounces first on its point.

    Secant iterations on the elevation, all settings at once through the full physics.
    """
    settings = _settings()
    n = len(settings)
    p0 = np.tile(np.asarray(position, float), (n, 1))
    target = np.array([[LANDING_STEP_X * land, DEPTH_Y[sp]] for _, land, sp in settings])
    speed = np.array([SPEED_MPS[sp] for _, _, sp in settings])
    azimuth = np.arctan2(target[:, 0] - p0[:, 0], p0[:, 1] - target[:, 1])
    dist = np.hypot(target[:, 0] - p0[:, 0], p0[:, 1] - target[:, 1])
    spins = [s for s, _, _ in settings]

    def landing_distance(elev: np.ndarray) -> np.ndarray:
        v = np.c_[speed * np.cos(elev) * np.sin(azimuth), -speed * np.cos(elev) * np.cos(azimuth),
                  speed * np.sin(elev)]
        w = np.array([_spin_vector(s, a) for s, a in zip(spins, azimuth, strict=True)])
        r = simulate(BallState(p0, v, w), DEFAULT, 1.2)
        has, _, p = r.events.first(EventKind.TABLE, n)
        d = np.hypot(p[:, 0] - p0[:, 0], p0[:, 1] - p[:, 1])
        return np.where(has, d, np.where(r.final.status == Status.NET, 0.0, 10.0))

    # Illinois regula falsi on the bracket [lo, hi]: netted balls count as short (f < 0), balls that
    # miss the table as long (f > 0), so the bracket always holds the low-trajectory solution.
    lo, hi = np.full(n, -0.15), np.full(n, 0.6)
    f_lo, f_hi = landing_distance(lo) - dist, landing_distance(hi) - dist
    if np.any(f_lo >= 0) or np.any(f_hi <= 0):
        raise ValueError(f"launcher at {position} cannot reach every setting's landing point; move it closer")
    side = np.zeros(n)
    e1 = 0.5 * (lo + hi)
    for _ in range(30):
        e1 = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        f1 = landing_distance(e1) - dist
        if np.all(np.abs(f1) < 2e-4):
            break
        up = f1 > 0
        # replace the end point of the same sign; halve the kept end's value when it stays twice
        hi, f_hi = np.where(up, e1, hi), np.where(up, f1, f_hi)
        lo, f_lo = np.where(up, lo, e1), np.where(up, f_lo, f1)
        f_lo = np.where(up & (side > 0), 0.5 * f_lo, f_lo)
        f_hi = np.where(~up & (side < 0), 0.5 * f_hi, f_hi)
        side = np.where(up, 1.0, -1.0)
    return {s: (float(a), float(e)) for s, a, e in zip(settings, azimuth, e1, strict=True)}


class Launcher:
    """Fires balls from `config.position` towards the robot's half."""

    def __init__(self, config: LauncherConfig | None = None):
        self.config = config or LauncherConfig()
        self._aim = calibrate(tuple(float(c) for c in self.config.position))

    def fire(self, rng: np.random.Generator, spin: str = "topspin", landing: int = 0, speed: int = 2) -> Shot:
        """One shot at the given setting, randomised around it."""
        if spin not in SPINS:
            raise ValueError(f"spin: expected one of {SPINS}, got {spin!r}")
        if landing not in LANDINGS:
            raise ValueError(f"landing: expected one of {LANDINGS}, got {landing!r}")
        if speed not in SPEEDS:
            raise ValueError(f"speed: expected one of {SPEEDS}, got {speed!r}")
        cfg = self.config
        azimuth, elevation = self._aim[(spin, landing, speed)]
        azimuth += rng.normal(0.0, cfg.aim_sigma_rad)
        elevation += rng.normal(0.0, cfg.aim_sigma_rad)
        s = SPEED_MPS[speed] * (1.0 + rng.normal(0.0, cfg.speed_sigma))
        v = s * np.array([math.cos(elevation) * math.sin(azimuth), -math.cos(elevation) * math.cos(azimuth),
                          math.sin(elevation)])
        w = _spin_vector(spin, azimuth) * (1.0 + rng.normal(0.0, cfg.spin_sigma))
        tilt = rng.normal(0.0, cfg.spin_axis_sigma_rad, 2)  # small rotation of the axis about y and z
        w = _rotate(w, np.array([0.0, 0.0, 1.0]), tilt[0])
        w = _rotate(w, v / np.linalg.norm(v), tilt[1])
        return Shot(spin, landing, speed, np.array(cfg.position, float), v, w)

    def fire_random(self, rng: np.random.Generator) -> Shot:
        """A shot at a setting drawn uniformly from the panel's 30 settings."""
        spin = SPINS[int(rng.integers(len(SPINS)))]
        landing = LANDINGS[int(rng.integers(len(LANDINGS)))]
        speed = SPEEDS[int(rng.integers(len(SPEEDS)))]
        return self.fire(rng, spin, landing, speed)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of v about the unit axis by angle (rad)."""
    axis = axis / np.linalg.norm(axis)
    return (v * math.cos(angle) + np.cross(axis, v) * math.sin(angle)
            + axis * np.dot(axis, v) * (1 - math.cos(angle)))
