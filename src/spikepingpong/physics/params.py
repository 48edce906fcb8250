"""Physical parameters of ball, table and racket, chosen by name.

Each default carries its source. ``PhysicsParams`` is frozen: an episode draws its own copy from
``RandomisationRanges`` (DESIGN §4: "randomise these per episode; the estimators never see the truth").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from spikepingpong import constants as C


@dataclass(frozen=True)
class PhysicsParams:
    """Every coefficient the ball physics uses. SI units throughout.

    Flight (DESIGN §4): dv/dt = g - k_D |v| v + a_M, dw/dt = -spin_decay * w, with
    k_D = rho C_D A / (2 m) and a_M = (rho A / 2 m) C_L(S) |v|^2 (w x v)/|w x v|,
    S = r |w x v| / |v|^2, C_L(S) = lift_max * tanh(lift_slope * S / lift_max).
    """

    gravity: float = C.GRAVITY  # m/s^2
    ball_radius: float = C.BALL_RADIUS  # m
    ball_mass: float = C.BALL_MASS  # kg
    # Air (ISA sea level at 20 C). C_D = 0.47 for a smooth sphere; MPI ball_models and DeepMind's
    # fitted flight model agree on k_D ~ 0.13 1/m (DESIGN §4).
    air_density: float = 1.20  # kg/m^3
    drag_coefficient: float = 0.47  # -
    # Magnus lift with saturation: the linear part lift_slope * S gives k_M ~ 0.0078 (DESIGN §4);
    # C_L saturates near 0.4 for spin parameters seen in play.
    lift_max: float = 0.4  # -
    lift_slope: float = 1.4  # -
    spin_decay: float = 0.005  # 1/s, lambda in dw/dt = -lambda w (DESIGN §4)
    # Table bounce, hollow-shell impulse model with Coulomb friction (Nakashima et al. 2010).
    # e: ITTF rule 2.1.3 (30 cm drop -> about 23 cm rebound); mu: 0.10-0.25 in the literature.
    table_restitution: float = 0.91  # -, e0 in e(v_n) = e0 - e1 |v_n|
    table_restitution_slope: float = 0.0  # s/m, e1 (0: a constant restitution)
    table_friction: float = 0.20  # -
    # Racket: inverted rubber, e_r(v_n) = e0 - e1 |v_n| and a tangential grip impulse k_p |u|
    # (gossardt/tt_rackets fits, DESIGN §4). racket_model "mirror" is the simpler fallback.
    racket_model: str = "rubber"  # "rubber" | "mirror"
    racket_restitution_0: float = 0.917  # -
    racket_restitution_slope: float = 0.0217  # s/m
    racket_grip: float = 1.84e-3  # kg
    mirror_restitution: float = 0.78  # -, the mirror law's constant e_r
    paddle_radius: float = C.PADDLE_RADIUS  # m

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "racket_model":
                if value not in ("rubber", "mirror"):
                    raise ValueError(f"racket_model: expected 'rubber' or 'mirror', got {value!r}")
                continue
            if not math.isfinite(value):
                raise ValueError(f"{f.name}: expected a finite number, got {value!r}")
            if value < 0:
                raise ValueError(f"{f.name}: expected a value >= 0, got {value!r}")
        if self.ball_radius <= 0 or self.ball_mass <= 0:
            raise ValueError(f"ball radius and mass must be > 0, got {self.ball_radius}, {self.ball_mass}")
        if self.table_restitution > 1:
            raise ValueError(f"table_restitution: expected a value in [0, 1], got {self.table_restitution}")
        if self.drag_coefficient > 0 or self.lift_max > 0:
            if self.air_density <= 0:
                raise ValueError("air_density must be > 0 when drag or lift is on")
        if self.racket_model == "rubber" and self.racket_grip / self.ball_mass >= 0.8:
            # Above 0.8 the tangential impulse k_p |u| would add energy to a hollow ball (see contact.py).
            raise ValueError(
                f"racket_grip / ball_mass: expected < 0.8, got {self.racket_grip / self.ball_mass:.3f}"
            )

    @property
    def area(self) -> float:
        """Cross-section of the ball, m^2."""
        return math.pi * self.ball_radius**2

    @property
    def drag_k(self) -> float:
        """k_D = rho C_D A / (2 m), 1/m (about 0.13 with the defaults)."""
        return self.air_density * self.drag_coefficient * self.area / (2 * self.ball_mass)

    @property
    def lift_k(self) -> float:
        """rho A / (2 m), 1/m: multiplies C_L(S) |v|^2 in the Magnus acceleration."""
        return self.air_density * self.area / (2 * self.ball_mass)

    @property
    def magnus_k(self) -> float:
        """The linear Magnus coefficient k_M = (rho A / 2 m) lift_slope r (about 0.0078)."""
        return self.lift_k * self.lift_slope * self.ball_radius

    @property
    def has_magnus(self) -> bool:
        return self.lift_max > 0 and self.lift_slope > 0 and self.air_density > 0

    def replace(self, **changes: float | str) -> PhysicsParams:
        return replace(self, **changes)  # type: ignore[arg-type]


LITERATURE = PhysicsParams()  # the literature values each field cites

# The default is the set identified from real trajectories (``spikepingpong identify physics``), shipped
# as JSON in physics/sets/ with its uncertainties, spin priors and provenance; where that file is
# absent, the literature values.
DEFAULT_SET_NAME = "mpi-identified"


def _shipped_params(name: str) -> PhysicsParams | None:
    """The params of a shipped set (physics/sets/NAME.json); None, with a warning, if the file is absent;
    a ValueError naming the file if it is damaged."""
    import json
    import warnings
    from pathlib import Path

    path = Path(__file__).with_name("sets") / f"{name}.json"
    if not path.is_file():
        warnings.warn(f"{path}: the identified parameter set is missing; using the literature values", stacklevel=2)
        return None
    try:
        return PhysicsParams(**json.loads(path.read_text())["params"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: the shipped parameter set is damaged ({exc}); reinstall the package") from None


DEFAULT = _shipped_params(DEFAULT_SET_NAME) or LITERATURE

# The paper's System 1 model (paper Algorithm 1): drag-free flight, no Magnus, and a bounce that
# only reverses v_z with the restitution (no friction, spin untouched).
PAPER_SYSTEM1 = PhysicsParams(
    drag_coefficient=0.0, lift_max=0.0, spin_decay=0.0, table_friction=0.0, racket_model="mirror"
)

PARAM_SETS: dict[str, PhysicsParams] = {"default": DEFAULT, "literature": LITERATURE, "paper-system1": PAPER_SYSTEM1}
if DEFAULT is not LITERATURE:
    PARAM_SETS[DEFAULT_SET_NAME] = DEFAULT


def get_params(name: str) -> PhysicsParams:
    """A named parameter set: 'default', 'literature', 'paper-system1' or a shipped identified set."""
    try:
        return PARAM_SETS[name]
    except KeyError:
        raise ValueError(f"unknown parameter set {name!r}; expected one of {sorted(PARAM_SETS)}") from None


def _around(name: str, half: float, relative: bool = False, lo: float = 0.0,
            hi: float = math.inf) -> tuple[float, float]:
    """(low, high) centred on DEFAULT's value of `name`, +-half (a fraction of it if relative), within [lo, hi]."""
    c = float(getattr(DEFAULT, name))
    h = half * c if relative else half
    return (max(lo, c - h), min(hi, c + h))


@dataclass(frozen=True)
class RandomisationRanges:
    """Per-episode ranges (low, high), centred on the defaults (identified from real throws, see
    physics/sets/), each as wide as the literature's spread: drag and lift vary with ball brand and
    air (C_D +-0.05, lift +-20 %), restitution and friction with table wear (e +-0.03, mu +-0.075:
    the spans of e 0.88-0.94 and mu 0.10-0.25, DESIGN §4), the rubber's restitution +-0.03. Spin decay
    is not identified by the data (under 1 s of flight): its literature span 0-0.02 1/s stays.
    """

    drag_coefficient: tuple[float, float] = field(default_factory=lambda: _around("drag_coefficient", 0.05))
    lift_slope: tuple[float, float] = field(default_factory=lambda: _around("lift_slope", 0.2, relative=True))
    lift_max: tuple[float, float] = field(default_factory=lambda: _around("lift_max", 0.2, relative=True))
    spin_decay: tuple[float, float] = (0.0, 0.02)
    table_restitution: tuple[float, float] = field(default_factory=lambda: _around("table_restitution", 0.03, hi=1.0))
    table_friction: tuple[float, float] = field(default_factory=lambda: _around("table_friction", 0.075))
    racket_restitution_0: tuple[float, float] = (0.887, 0.947)
    racket_grip: tuple[float, float] = (1.6e-3, 2.0e-3)

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = getattr(self, f.name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
                raise ValueError(f"{f.name}: expected 0 <= low <= high, got ({lo}, {hi})")

    def drawn(self, params: PhysicsParams) -> dict[str, float]:
        """The values of params in the fields these ranges vary: what a run records of its physics."""
        return {f.name: float(getattr(params, f.name)) for f in fields(self)}

    def sample(self, rng: np.random.Generator, base: PhysicsParams = DEFAULT) -> PhysicsParams:
        """One episode's parameters: each ranged field drawn uniformly, the rest taken from `base`."""
        drawn = {f.name: float(rng.uniform(*getattr(self, f.name))) for f in fields(self)}
        return replace(base, **drawn)  # type: ignore[arg-type]
