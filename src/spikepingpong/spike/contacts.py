"""Simulated contact recordings with their exact truth, for judging the contact measurement.

A random contact: the paddle near the hitting plane, turned up to 25 deg from facing the opponent,
the ball meeting it at a random offset (up to 50 mm from the centre) with 3-8 m/s into the face and
up to ~1 m/s across it, the paddle swinging along its normal at up to 1.2 m/s. The spike camera
stands 2 m away, 20-35 deg off the face's normal (seen square-on, a bounce runs along the line of
sight and leaves no trace in the image), with a 1500 px lens on a 1000 x 1000 sensor (Spike M1K40):
the blade spans ~110 px. Only a 256 x 256 region of interest around the expected contact is
simulated, for 100 ticks (5 ms at 20 kHz) centred on the contact time, the scene sampled every 2 ticks.
"""

from __future__ import annotations

import time

import numpy as np

from spikepingpong.geometry import look_at, rot
from spikepingpong.spike.measure import ContactMeasurement, MeasureConfig, measure_contact
from spikepingpong.spike.scene import Contact, PinholeCamera, Renderer, make_contact, roi_camera
from spikepingpong.spike.sensor import SensorConfig, SpikeSensor, preset

SENSOR_SIDE = 1000  # px, the Spike M1K40's 1000 x 1000
ROI = 256  # px
FOCAL_PX = 1500.0
CAMERA_DISTANCE = 2.0  # m
TICKS = 100
SAMPLE_EVERY = 2  # ticks between rendered scene samples
_FACING_OPPONENT = np.column_stack([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])  # paddle x, y, z


def random_contact(rng: np.random.Generator) -> tuple[Contact, PinholeCamera]:
    axis = rng.normal(size=3)
    R = rot(axis / np.linalg.norm(axis), np.radians(rng.uniform(0, 25))) @ _FACING_OPPONENT
    radius, angle = 0.05 * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
    offset_mm = 1000 * radius * np.array([np.cos(angle), np.sin(angle)])
    n = R[:, 2]
    v_in = -rng.uniform(3, 8) * n + R[:, :2] @ rng.normal(0, 0.8, 2)
    centre = np.array([rng.uniform(-0.2, 0.2), -1.57, rng.uniform(0.1, 0.3)])
    contact = make_contact(centre, R, offset_mm, v_in, paddle_velocity=n * rng.uniform(0, 1.2))
    side = np.cross(n, rng.normal(size=3))
    view = rot(side / np.linalg.norm(side), np.radians(rng.uniform(20, 35))) @ n
    # the full sensor aims near the hitting region; the region of interest follows the expected contact
    aim = centre + rng.normal(0, 0.02, 3)
    sensor = PinholeCamera(FOCAL_PX, SENSOR_SIDE / 2, SENSOR_SIDE / 2, SENSOR_SIDE, SENSOR_SIDE,
                           look_at(centre + CAMERA_DISTANCE * view, aim))
    cam, _ = roi_camera(sensor, centre + rng.normal(0, 0.005, 3), ROI)
    return contact, cam


def record(contact: Contact, cam: PinholeCamera, sensor: SensorConfig, rng: np.random.Generator | int | None,
           ticks: int = TICKS, sample_every: int = SAMPLE_EVERY, t0: float | None = None) -> np.ndarray:
    """The spike recording (ticks, H, W) of `contact` through `cam` from time t0 (s; default: the
    contact at tick ticks / 2, as a perfectly triggered camera would have it)."""
    renderer = Renderer(cam)
    if t0 is None:
        t0 = contact.t_contact - 0.5 * ticks / sensor.rate_hz
    times = t0 + np.arange(0, ticks + 1, sample_every) / sensor.rate_hz
    radiance = np.empty((len(times), cam.height, cam.width, 3))
    for k, t in enumerate(times):
        renderer.radiance(contact, t, out=radiance[k])
    return SpikeSensor(cam.height, cam.width, sensor, rng).record(times, radiance, t0, ticks)


def evaluate(n: int, seed: int = 0, sensor_preset: str = "noisy", config: MeasureConfig | None = None,
             progress=None) -> dict:
    """Measure n simulated contacts; errors against the physics' exact contact offsets."""
    rng = np.random.default_rng(seed)
    sensor = preset(sensor_preset, bayer=True)
    errors: list[np.ndarray] = []
    failures: dict[str, int] = {}
    measure_s: list[float] = []
    for _ in range(n):
        contact, cam = random_contact(rng)
        spikes = record(contact, cam, sensor, int(rng.integers(2**32)))
        t0 = time.perf_counter()
        m: ContactMeasurement = measure_contact(spikes, cam.f, (cam.cx, cam.cy), config=config)
        measure_s.append(time.perf_counter() - t0)
        if m.ok:
            errors.append(m.offset_mm - contact.offset_mm)
        else:
            reason = m.reason or "unknown"
            failures[reason] = failures.get(reason, 0) + 1
        if progress is not None:
            progress()
    e = np.array(errors).reshape(-1, 2)
    return {
        "contacts": n, "measured": int(len(e)), "not_measured": failures, "sensor": sensor_preset,
        "mae_mm": np.abs(e).mean(0).tolist() if len(e) else [None, None],
        "rmse_mm": np.sqrt((e**2).mean(0)).tolist() if len(e) else [None, None],
        "p95_abs_mm": np.percentile(np.abs(e), 95, axis=0).tolist() if len(e) else [None, None],
        "measure_s_median": float(np.median(measure_s)),
    }
