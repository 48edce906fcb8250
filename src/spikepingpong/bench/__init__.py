"""Benchmarks registered by name; each prints ours beside the paper's figure or the target."""

from __future__ import annotations

from collections.abc import Callable

BENCHMARKS: dict[str, str] = {
    "physics": "flights per second of the vectorised ball physics, beside the scalar reference",
}


def get_benchmark(name: str) -> tuple[Callable[[], dict], Callable[[dict], list[tuple[str, str, str]]]]:
    """(run() -> result dict, rows(result) -> table rows) of the benchmark `name`."""
    if name == "physics":
        from spikepingpong.bench import physics

        return physics.run, physics.rows
    raise ValueError(f"unknown benchmark {name!r}; expected one of {sorted(BENCHMARKS)}")
