"""Compact pickles of per-step logs: a list of equal-shape numeric arrays (a trajectory sampled every 1 ms,
every EGM cycle's joints) pickles as one array and comes back as a list of the same arrays. Pickling
thousands of small arrays one by one costs tens of milliseconds a shot, which a worker pays for every shot
it returns. Only lists that own their arrays are stacked: a list another attribute of the object also holds,
or one that holds an array twice, pickles as it is, so that what they share is shared after unpickling."""

from __future__ import annotations

from typing import Any

import numpy as np


class _Stacked:
    """A list of arrays of one shape and dtype, stored as one array (unpickled back into the list)."""

    def __init__(self, array: np.ndarray):
        self.array = array


def _stackable(v: Any) -> bool:
    if not isinstance(v, list) or len(v) < 2 or not all(type(a) is np.ndarray for a in v):
        return False
    first = v[0]
    if first.ndim == 0 or first.dtype.kind not in "biufc":  # 0-d or object arrays would come back as scalars
        return False
    if len({id(a) for a in v}) != len(v):
        return False
    return all(a.shape == first.shape and a.dtype == first.dtype for a in v)


def pack_state(state: dict[str, Any]) -> dict[str, Any]:
    """`state` (an object's __dict__) with each list of equal-shape arrays that it alone holds stacked."""
    ids = [id(v) for v in state.values() if isinstance(v, list)]
    shared = {i for i in ids if ids.count(i) > 1}
    return {k: _Stacked(np.stack(v)) if id(v) not in shared and _stackable(v) else v for k, v in state.items()}


def unpack_state(state: dict[str, Any]) -> dict[str, Any]:
    """The inverse of `pack_state`: each stacked array back into a list of independent arrays."""
    return {k: [v.array[i].copy() for i in range(len(v.array))] if isinstance(v, _Stacked) else v
            for k, v in state.items()}


class CompactPickle:
    """Mixin: instances pickle their own lists of equal-shape arrays as one array each (`pack_state`);
    copy.copy stays a plain shallow copy."""

    def __getstate__(self) -> dict[str, Any]:
        return pack_state(self.__dict__)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(unpack_state(state))

    def __copy__(self):
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        return new


__all__ = ["CompactPickle", "pack_state", "unpack_state"]
