"""Compact pickles of per-step logs: a list of equal-shape float arrays (a trajectory sampled every 1 ms,
every EGM cycle's joints) pickles as one array and comes back as the same list. Pickling thousands of
small arrays one by one costs tens of milliseconds a shot, which a worker pays for every shot it returns."""

from __future__ import annotations

from typing import Any

import numpy as np


class _Stacked:
    """A list of arrays of one shape and dtype, stored as one array (unpickled back into the list)."""

    __slots__ = ("array",)

    def __init__(self, array: np.ndarray):
        self.array = array


def _stackable(v: Any) -> bool:
    if not isinstance(v, list) or len(v) < 2 or not all(type(a) is np.ndarray for a in v):
        return False
    first = v[0]
    return all(a.shape == first.shape and a.dtype == first.dtype for a in v)


def pack_state(state: dict[str, Any]) -> dict[str, Any]:
    """`state` (an object's __dict__) with each list of equal-shape arrays stacked into one array."""
    return {k: _Stacked(np.stack(v)) if _stackable(v) else v for k, v in state.items()}


def unpack_state(state: dict[str, Any]) -> dict[str, Any]:
    """The inverse of `pack_state`: each stacked array back into a list of independent arrays."""
    return {k: [a.copy() for a in v.array] if isinstance(v, _Stacked) else v for k, v in state.items()}


class CompactPickle:
    """Mixin: instances pickle their lists of equal-shape arrays as one array each (same object after)."""

    def __getstate__(self) -> dict[str, Any]:
        return pack_state(self.__dict__)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(unpack_state(state))
