"""Benchmarks registered by name; each prints ours beside the paper's figure or the target."""

from __future__ import annotations

from collections.abc import Callable

BENCHMARKS: dict[str, str] = {
    "physics": "flights per second of the compiled ball physics, beside the scalar reference",
    "kinematics": "IK for one pose and a batch, and planning one strike",
    "egm": "a 10 s EGM session at 250 Hz over UDP loopback against the fake controller",
    "spike": "spike .dat decoding, the sensor simulator, and contact measurement accuracy",
    "prediction": "hitting-plane error of System 1 and of the physics predictor, 300/200/100 ms ahead",
    "detection": "ball detectors on 2,000 rendered frames with blur, lighting and occlusion",
    "loop": "the runtime loop's compute per camera frame and per EGM cycle, and the sim backend's speed",
    "policies": "the time per decision, batch 1, one core: IMPACT, the stroke planner, System 2, the RNN, ACT and "
                "Diffusion Policy",
    "camera-model": "the camera model against rendered frames on the same shots: measurement and hit-point errors",
    "collect": "data-collection episodes per second on one worker, and the time for the paper's datasets",
    "safety": "a fuzzer: hostile command streams into every arm backend, what leaves the gate against the limits",
}


def get_benchmark(name: str) -> tuple[Callable[[], dict], Callable[[dict], list[tuple[str, str, str]]]]:
    """(run() -> result dict, rows(result) -> table rows) of the benchmark `name`."""
    if name in BENCHMARKS:
        import importlib

        mod = importlib.import_module(f"spikepingpong.bench.{name.replace('-', '_')}")
        return mod.run, mod.rows
    raise ValueError(f"unknown benchmark {name!r}; expected one of {sorted(BENCHMARKS)}")
