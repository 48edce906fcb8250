"""Named parameter sets identified from data: the physics, the spin priors that go with it, and where
they came from. Each set is a JSON file in ``physics/sets/`` written by ``spikepingpong identify physics``.

A spin prior is a Gaussian on a ball's initial spin (rad/s, world frame). Spin is weakly observable
over a short look at the ball (``../shared/notes``: 0.15 s leaves it almost free), so every fit of a
throw's start carries one: the generic prior, from real play, or, when a throw records its launcher's
settings and the set has seen those settings, the spins identified for them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from spikepingpong.physics.params import PhysicsParams

SETS_DIR = Path(__file__).with_name("sets")


@dataclass(frozen=True)
class SpinPrior:
    """w ~ N(mean, cov): mean (3,) rad/s, cov (3, 3) (rad/s)^2, world frame."""

    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.mean, float).reshape(-1)
        c = np.asarray(self.cov, float)
        if m.shape != (3,) or c.shape != (3, 3):
            raise ValueError(f"SpinPrior: expected mean (3,) and cov (3, 3), got {m.shape} and {c.shape}")
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(c))):
            raise ValueError("SpinPrior: expected finite mean and covariance")
        c = 0.5 * (c + c.T)
        if np.linalg.eigvalsh(c).min() <= 0:
            raise ValueError("SpinPrior: expected a positive definite covariance")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "cov", c)

    @property
    def sqrt_info(self) -> np.ndarray:
        """(3, 3) L^-1 with cov = L L^T: the whitened prior residual is sqrt_info @ (w - mean)."""
        return np.linalg.inv(np.linalg.cholesky(self.cov))

    def as_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "cov": self.cov.tolist()}

    @staticmethod
    def from_dict(d: dict) -> SpinPrior:
        return SpinPrior(np.asarray(d["mean"], float), np.asarray(d["cov"], float))


# Real spins: the second moment E[w w^T] of the 15,792 DeepMind ball states (rallies and serves pooled;
# google-deepmind/competitive_robot_table_tennis, CC BY 4.0), as a zero-mean Gaussian: the spread of spin
# in real play without assuming topspin or backspin (their mean, 26 rad/s of topspin, is a rally habit).
GENERIC_SPIN_PRIOR = SpinPrior(np.zeros(3), np.array([[2280.0, 112.0, -81.0], [112.0, 686.0, 218.0],
                                                      [-81.0, 218.0, 601.0]]))


def _same_launch(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return len(a) == len(b) and all(math.isclose(x, y, rel_tol=1e-6, abs_tol=1e-9) for x, y in zip(a, b, strict=True))


@dataclass(frozen=True)
class SpinPriors:
    """The generic prior, and the priors identified for launcher settings (a throw's ``launch``)."""

    generic: SpinPrior = GENERIC_SPIN_PRIOR
    by_launch: tuple[tuple[tuple[float, ...], SpinPrior], ...] = ()

    def for_launch(self, launch: tuple[float, ...] | None) -> SpinPrior:
        """The prior for a throw fired with these settings: the identified one if known, else generic."""
        if launch is not None:
            for key, prior in self.by_launch:
                if _same_launch(key, launch):
                    return prior
        return self.generic

    def knows(self, launch: tuple[float, ...] | None) -> bool:
        return launch is not None and any(_same_launch(k, launch) for k, _ in self.by_launch)

    def as_dict(self) -> dict:
        return {"generic": self.generic.as_dict(),
                "by_launch": [{"launch": list(k), **p.as_dict()} for k, p in self.by_launch]}

    @staticmethod
    def from_dict(d: dict) -> SpinPriors:
        return SpinPriors(SpinPrior.from_dict(d["generic"]),
                          tuple((tuple(float(a) for a in e["launch"]), SpinPrior.from_dict(e))
                                for e in d.get("by_launch", [])))


GENERIC_ONLY = SpinPriors()


@dataclass(frozen=True)
class ParamSet:
    """A named, identified parameter set: params, their 1-sigma uncertainty, spin priors, provenance and
    the figures measured with it (held-out throws named in the provenance)."""

    name: str
    params: PhysicsParams
    spin_priors: SpinPriors
    uncertainty: dict
    provenance: dict
    figures: dict

    def as_dict(self) -> dict:
        p = {f.name: getattr(self.params, f.name) for f in fields(self.params)}
        return {"name": self.name, "params": p, "uncertainty": self.uncertainty,
                "spin_priors": self.spin_priors.as_dict(), "provenance": self.provenance, "figures": self.figures}

    @staticmethod
    def from_dict(d: dict) -> ParamSet:
        known = {f.name for f in fields(PhysicsParams)}
        unknown = set(d["params"]) - known
        if unknown:
            raise ValueError(f"parameter set {d.get('name')!r}: unknown parameters {sorted(unknown)}")
        return ParamSet(str(d["name"]), PhysicsParams(**d["params"]), SpinPriors.from_dict(d["spin_priors"]),
                        dict(d.get("uncertainty", {})), dict(d.get("provenance", {})), dict(d.get("figures", {})))


def load_param_set(path: Path | str) -> ParamSet:
    """A parameter set from its JSON file; a clear ValueError if it is not one."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        return ParamSet.from_dict(d)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such parameter set file") from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ValueError(f"{path}: not a JSON parameter set") from None
    except KeyError as exc:
        raise ValueError(f"{path}: not a parameter set (no {exc} entry)") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a valid parameter set: {exc}") from None


def shipped_sets() -> dict[str, Path]:
    """The parameter sets shipped with the package, by name."""
    return {p.stem: p for p in sorted(SETS_DIR.glob("*.json"))}


def shipped(name: str) -> ParamSet:
    sets = shipped_sets()
    if name not in sets:
        raise ValueError(f"no shipped parameter set {name!r}; shipped: {sorted(sets)}")
    return load_param_set(sets[name])


def default_set() -> ParamSet:
    """The set behind ``DEFAULT``: the shipped identified set if present, else the literature values
    with the generic spin prior."""
    from spikepingpong.physics.params import DEFAULT_SET_NAME, LITERATURE

    sets = shipped_sets()
    if DEFAULT_SET_NAME in sets:
        return load_param_set(sets[DEFAULT_SET_NAME])
    return ParamSet("literature", LITERATURE, GENERIC_ONLY, {}, {"source": "literature values (params.py)"}, {})


def resolve(name_or_path: str) -> ParamSet:
    """A parameter set by name ('default', 'literature', 'paper-system1', a shipped set) or JSON path."""
    from spikepingpong.physics.params import PARAM_SETS

    if name_or_path.endswith(".json") or "/" in name_or_path:
        return load_param_set(name_or_path)
    if name_or_path == "default":
        return default_set()
    if name_or_path in shipped_sets():
        return shipped(name_or_path)
    if name_or_path in PARAM_SETS:
        return ParamSet(name_or_path, PARAM_SETS[name_or_path], GENERIC_ONLY, {}, {}, {})
    raise ValueError(f"unknown parameter set {name_or_path!r}; expected a JSON file or one of "
                     f"{sorted(set(PARAM_SETS) | set(shipped_sets()))}")
