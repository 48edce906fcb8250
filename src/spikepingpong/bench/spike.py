"""`spikepingpong bench spike`: decoding, simulating and measuring spike recordings.

- decode: packed .dat -> bool frames, one core, from a warm page cache (GB/s of packed input);
- simulate: the noisy Bayer sensor on precomputed radiance, pixel-ticks per second, and the wall time of
  a 10 ms window (200 ticks) of a 400 x 400 region;
- measure: the contact pipeline's time per contact, and its accuracy on simulated contacts against the
  physics' exact offsets (the issue's 500 by default).
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from spikepingpong.spike.io import DatFile, encode
from spikepingpong.spike.sensor import SpikeSensor, preset

TARGETS = {"decode_gb_per_s": 1.0, "window_400_s": 0.2, "mae_mm": 2.0}


def _decode_rate() -> float:
    rng = np.random.default_rng(0)
    frames = rng.random((60, 1000, 1000)) < 0.2
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "bench.dat")
        with open(path, "wb") as fh:
            for _ in range(4):  # 240 frames, 30 MB
                fh.write(encode(frames))
        f = DatFile(path, 1000, 1000)
        for _ in f.blocks():  # warm the page cache
            pass
        best = 0.0
        for _ in range(3):
            t0 = time.perf_counter()
            n = 0
            for _, bits in f.blocks():
                n += bits.shape[0]
            best = max(best, n * f.frame_bytes / (time.perf_counter() - t0) / 1e9)
        del f
    return best


def _simulate() -> tuple[float, float, float, float]:
    """(pixel-ticks/s, the 400 x 400 window's wall time s, the kernel's first call s (compile, or its
    cache's load), the numpy reference's wall time s)."""
    rng = np.random.default_rng(1)
    radiance = rng.random((41, 400, 400, 3)) * 0.5
    times = np.linspace(0.0, 0.010, 41)
    sensor = SpikeSensor(400, 400, preset("noisy", bayer=True), rng=0)
    t0 = time.perf_counter()
    sensor.record(times[:3], radiance[:3], 0.0, 1)  # compile (or load from the cache)
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        sensor.record(times, radiance, 0.0, 200)
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    SpikeSensor(400, 400, preset("noisy", bayer=True), rng=0).record_reference(times, radiance, 0.0, 200)
    reference = time.perf_counter() - t0
    return 400 * 400 * 200 / best, best, first, reference


def _sample_psnr() -> dict | None:
    """TFP and TFI PSNR on the shared Spike-Zoo sample against its ground truth, if the data is here."""
    import cv2

    from spikepingpong.sim.human import default_data_dir
    from spikepingpong.spike.io import read_dat
    from spikepingpong.spike.reconstruct import psnr, tfi, tfp

    folder = default_data_dir() / "spikezoo_sample"
    if not (folder / "data.dat").exists():
        return None
    spikes = read_dat(folder / "data.dat", 250, 400)
    truth = cv2.imread(str(folder / "data.png"), cv2.IMREAD_GRAYSCALE)
    return {"tfp_41_db": psnr(tfp(spikes, 150, 20), truth), "tfi_db": psnr(tfi(spikes, 150), truth)}


def run(contacts: int = 500, seed: int = 2026) -> dict:
    from spikepingpong.spike.contacts import evaluate

    decode = _decode_rate()
    sample = _sample_psnr()
    rate, wall, first, reference = _simulate()
    t0 = time.perf_counter()
    acc = evaluate(contacts, seed=seed)
    return {"decode_gb_per_s": decode, "simulate_pixel_ticks_per_s": rate, "window_400_s": wall,
            "kernel_first_call_s": first, "window_400_reference_s": reference,
            "measure_s_per_contact": acc["measure_s_median"], "accuracy": acc,
            "accuracy_wall_s": time.perf_counter() - t0, "sample_psnr": sample, "targets": TARGETS}


def rows(r: dict) -> list[tuple[str, str, str]]:
    a = r["accuracy"]
    mae = a["mae_mm"]
    return [
        ("decode packed .dat, one core", f"{r['decode_gb_per_s']:.2f} GB/s", "target >= 1 GB/s"),
        ("simulate, noisy Bayer sensor", f"{r['simulate_pixel_ticks_per_s'] / 1e6:.0f} M pixel-ticks/s", ""),
        ("10 ms window (200 ticks), 400 x 400, compiled kernel", f"{r['window_400_s']:.2f} s (best of 3)",
         f"target <= 0.2 s; numpy reference {r['window_400_reference_s']:.2f} s in the same run"),
        ("  the kernel's first call (compile, or load from the cache)", f"{r['kernel_first_call_s']:.2f} s", ""),
        ("PSNR on the shared sample, TFP 41 / TFI",
         "-" if r["sample_psnr"] is None else "{tfp_41_db:.1f} / {tfi_db:.1f} dB".format(**r["sample_psnr"]),
         "against data.png"),
        ("measurement time per contact", f"{1000 * r['measure_s_per_contact']:.0f} ms", ""),
        (f"offset MAE on {a['contacts']} contacts (x, y)",
         "-" if mae[0] is None else f"{mae[0]:.2f}, {mae[1]:.2f} mm", "target <= 2 mm per axis"),
        ("contacts not measured", f"{a['contacts'] - a['measured']}", "reported, never guessed"),
    ]
