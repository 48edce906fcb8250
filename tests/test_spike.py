"""The spike camera: the .dat format (golden sample), the sensor, reconstruction and measurement."""

from __future__ import annotations

import json
import tracemalloc
import warnings

import cv2
import numpy as np
import pytest

from conftest import need_data
from spikepingpong.cli import main
from spikepingpong.spike import (
    DatFile,
    SpikeFormatError,
    SpikeSensor,
    demosaic,
    geometry_warning,
    measure_contact,
    preset,
    psnr,
    read_dat,
    tfi,
    tfp,
    write_dat,
)
from spikepingpong.spike.io import encode
from spikepingpong.spike.sensor import FIRE_TOLERANCE, mosaic, tick_integrals

SAMPLE = ("spikezoo_sample", "data.dat")


def test_golden_sample_decodes_upright():
    path = need_data(*SAMPLE)
    truth = cv2.imread(str(need_data("spikezoo_sample", "data.png")), cv2.IMREAD_GRAYSCALE)
    spikes = read_dat(path, 250, 400)
    assert spikes.shape == (301, 250, 400) and spikes.dtype == bool
    mean = spikes[130:171].mean(0)  # the 41-frame window around the centre frame 150
    assert np.corrcoef(mean.ravel(), truth.ravel())[0, 1] >= 0.98
    assert np.corrcoef(mean[::-1].ravel(), truth.ravel())[0, 1] < 0.2  # the flip matters
    assert encode(spikes) == path.read_bytes()  # written back byte for byte
    assert psnr(tfp(spikes, 150, 20), truth) > 30.0  # measured 31.6 dB
    assert psnr(tfi(spikes, 150), truth) > 20.0  # measured 22.6 dB


def test_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    s = rng.random((7, 16, 24)) < 0.3
    write_dat(tmp_path / "a.dat", s)
    np.testing.assert_array_equal(read_dat(tmp_path / "a.dat", 16, 24), s)
    raw = rng.random((2, 1000, 1000)) < 0.1
    write_dat(tmp_path / "raw.dat", raw, layout="raw1000")
    assert (tmp_path / "raw.dat").stat().st_size == 2 * 128_000  # 12 header bits per 500-pixel half-row
    f = DatFile(tmp_path / "raw.dat", 1000, 1000)
    assert f.layout == "raw1000"
    np.testing.assert_array_equal(f.read(), raw)
    np.testing.assert_array_equal(f[1], raw[1])


def test_bad_sizes_are_never_silently_misread(tmp_path):
    s = np.random.default_rng(1).random((3, 8, 8)) < 0.5
    data = encode(s)
    (tmp_path / "trunc.dat").write_bytes(data + data[:5])
    with pytest.warns(UserWarning, match="5 trailing bytes"):
        got = read_dat(tmp_path / "trunc.dat", 8, 8)
    np.testing.assert_array_equal(got, s)  # the partial frame is not returned
    with pytest.raises(SpikeFormatError, match="not a whole number"):
        read_dat(tmp_path / "trunc.dat", 8, 8, strict=True)
    with pytest.raises(SpikeFormatError, match="less than one"):
        read_dat(tmp_path / "trunc.dat", 100, 100)
    with pytest.raises(SpikeFormatError, match="multiple of 8"):
        read_dat(tmp_path / "trunc.dat", 3, 5)
    with pytest.raises(FileNotFoundError):
        read_dat(tmp_path / "missing.dat", 8, 8)


def test_wrong_width_is_flagged():
    path = need_data(*SAMPLE)
    good = DatFile(path, 250, 400).window_mean(150, 20)
    bad = DatFile(path, 200, 500).window_mean(150, 20)  # same bytes per frame, wrong geometry
    assert geometry_warning(good) is None
    assert "sheared" in geometry_warning(bad)


def test_reading_in_blocks_needs_only_a_block_of_memory(tmp_path):
    frames = np.random.default_rng(2).random((4, 1000, 1000)) < 0.2
    path = tmp_path / "long.dat"
    with open(path, "wb") as fh:
        for _ in range(25):  # 100 frames of 1000 x 1000 (12.5 MB packed, 100 MB decoded)
            fh.write(encode(frames))
    f = DatFile(path, 1000, 1000)
    tracemalloc.start()
    total = 0
    for _, bits in f.blocks():
        total += int(bits[:, :10, :10].sum())
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert total > 0
    assert peak < 5_000_000  # a 1-frame block is 1 MB decoded; the whole file would be 100 MB


def _reference_fire(increments, theta, charge):
    """Integrate-and-fire one pixel at a time, one tick at a time."""
    n, h, w = increments.shape
    out = np.zeros((n, h, w), bool)
    for i in range(h):
        for j in range(w):
            a = charge[i, j]
            for k in range(n):
                a += increments[k, i, j]
                if a >= theta[i, j] * (1 - FIRE_TOLERANCE):
                    out[k, i, j] = True
                    a -= theta[i, j]
    return out


def test_vectorised_sensor_equals_the_per_pixel_loop():
    rng = np.random.default_rng(3)
    times = np.sort(rng.uniform(0, 0.002, 9))
    radiance = rng.random((9, 6, 5))
    for name in ("ideal", "noisy"):
        sensor = SpikeSensor(6, 5, preset(name), rng=4)
        theta, charge = sensor.theta.copy(), sensor.charge.copy()
        integrals = tick_integrals(times, radiance, 0.0, sensor.config.tick, 40)
        inc = sensor.increments(integrals)
        np.testing.assert_array_equal(sensor.fire(inc), _reference_fire(inc, theta, charge))


@pytest.mark.parametrize("name,bayer", [("ideal", False), ("ideal", True), ("noisy-no-shot", True)])
def test_compiled_sensor_equals_the_numpy_reference(name, bayer):
    """Without shot noise, the kernel and the reference fire the same spikes, tick by tick, over sample
    times that start before the window and fall inside ticks."""
    from dataclasses import replace

    rng = np.random.default_rng(7)
    times = np.sort(rng.uniform(-4e-4, 6e-3, 17))
    radiance = rng.random((17, 12, 9, 3)) * 0.7
    cfg = replace(preset("noisy", bayer=bayer), shot_electrons=0.0) if name.startswith("noisy") \
        else preset(name, bayer=bayer)
    rad = radiance if bayer else radiance[..., 0]
    a, b = SpikeSensor(12, 9, cfg, rng=2), SpikeSensor(12, 9, cfg, rng=2)
    for t0 in (-1e-3, 5e-3):  # from before the first sample, then on: the charge carries on alike
        np.testing.assert_array_equal(a.record(times, rad, t0, 100), b.record_reference(times, rad, t0, 100))
        np.testing.assert_allclose(a.charge, b.charge, atol=1e-12)


def _kernel_normal_numpy(seed, pixel, tick):
    """The kernel's counter-based standard normal (`sensor._normal`), in numpy uint64 arithmetic."""
    u = np.uint64
    with np.errstate(over="ignore"):
        z = (u(seed) ^ (pixel.astype(u) * u(0x9E3779B97F4A7C15)) ^ (u(tick) * u(0xD1B54A32D192ED03))) \
            + u(0x9E3779B97F4A7C15)
        x = (z ^ (z >> u(30))) * u(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> u(27))) * u(0x94D049BB133111EB)
    x = x ^ (x >> u(31))
    m = u(0xFFFF)
    total = ((x & m).astype(float) + ((x >> u(16)) & m).astype(float) + ((x >> u(32)) & m).astype(float)
             + (x >> u(48)).astype(float))
    return ((total + 2.0) * (1.0 / 65536.0) - 2.0) * 1.7320508075688772


def test_compiled_sensor_with_shot_noise_equals_its_numpy_rendition():
    """With shot noise, the kernel fires the spikes that the reference integrals and its own noise
    generator (rendered in numpy) give, tick by tick: the noise path is checked value for value."""
    from spikepingpong.spike.sensor import RadianceIntegral

    rng = np.random.default_rng(9)
    times = np.sort(rng.uniform(-4e-4, 6e-3, 17))
    radiance = rng.random((17, 12, 9, 3)) * 0.7
    cfg = preset("noisy", bayer=True)
    a, b = SpikeSensor(12, 9, cfg, rng=2), SpikeSensor(12, 9, cfg, rng=2)
    got = a.record(times, radiance, 0.0, 100)
    seed = int(b.rng.integers(0, 2**63))  # what record draws for the kernel's noise
    integral = RadianceIntegral(times, mosaic(radiance))
    tick, e = cfg.tick, cfg.shot_electrons / cfg.threshold
    pixel = np.arange(12 * 9).reshape(12, 9)
    charge, want = b.charge.copy(), np.empty_like(got)
    for m in range(100):
        mean = integral.ticks(m * tick, tick, 1)[0] * b.gain + cfg.dark_rate_hz * tick * cfg.threshold
        mean = np.maximum(mean + _kernel_normal_numpy(seed, pixel, m) * np.sqrt(np.maximum(mean, 0.0) / e), 0.0)
        charge += mean
        want[m] = charge >= b.theta * (1.0 - FIRE_TOLERANCE)
        charge -= want[m] * b.theta
    assert 0.05 < got.mean() < 0.95
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(a.charge, charge, atol=1e-12)


def test_compiled_sensor_noise_has_the_references_statistics_and_is_deterministic():
    import numba

    rng = np.random.default_rng(8)
    times = np.linspace(0.0, 0.01, 11)
    radiance = rng.random((11, 40, 40, 3)) * 0.5
    a = SpikeSensor(40, 40, preset("noisy", bayer=True), rng=1).record(times, radiance, 0.0, 200)
    b = SpikeSensor(40, 40, preset("noisy", bayer=True), rng=1).record_reference(times, radiance, 0.0, 200)
    assert a.mean() == pytest.approx(b.mean(), rel=0.01)
    assert a.sum(0).std() == pytest.approx(b.sum(0).std(), rel=0.05)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = SpikeSensor(40, 40, preset("noisy", bayer=True), rng=1).record(times, radiance, 0.0, 200)
    finally:
        numba.set_num_threads(threads)
    np.testing.assert_array_equal(one, a)  # the same seed gives the same spikes, on any number of threads


def test_the_numba_cache_goes_where_jit_chose_not_into_the_package(tmp_path):
    import os
    import subprocess
    import sys

    code = ("import spikepingpong.spike.sensor, numba; print(numba.config.CACHE_DIR)")
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    env.pop("NUMBA_CACHE_DIR", None)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    from spikepingpong._jit import source_key

    assert r.stdout.strip() == str(tmp_path / "spikepingpong" / "numba" / source_key())
    # a process it starts inherits the folder as chosen, not a folder inside it
    env["NUMBA_CACHE_DIR"] = r.stdout.strip()
    r2 = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r2.returncode == 0 and r2.stdout.strip() == r.stdout.strip(), r2.stderr


def test_each_version_of_the_sources_has_a_numba_cache_of_its_own(tmp_path):
    """numba re-checks only a kernel's own file; a kernel compiled into one from another file (the RK4 step
    into the planner's) would run its old build from the cache without this."""
    from spikepingpong._jit import source_key

    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    (tmp_path / "notes.txt").write_text("not a source")
    key = source_key(tmp_path)
    assert len(key) == 16 and source_key(tmp_path) == key
    (tmp_path / "notes.txt").write_text("changed, still not a source")
    assert source_key(tmp_path) == key
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    assert source_key(tmp_path) != key
    assert source_key() == source_key()  # the package's own, stable within a version


def test_tick_integrals_before_the_first_sample_are_held_then_linear():
    got = tick_integrals(np.array([2e-4, 5e-4, 9e-4]), np.array([1.0, 0.0, 1.0]).reshape(3, 1, 1), 0.0, 1e-4, 6)
    np.testing.assert_allclose(got.ravel(), [1.0, 1.0, 5 / 6, 0.5, 1 / 6, 0.125])


def test_an_unwritable_cache_folder_still_imports_and_runs(tmp_path):
    """A read-only install, or a cache folder nobody can write (here: under a file, which even root
    cannot make a folder in): numba compiles in memory instead."""
    import os
    import subprocess
    import sys

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code = ("from spikepingpong import _jit; import numpy as np; from spikepingpong.spike.sensor import "
            "SpikeSensor, preset; s = SpikeSensor(4, 4, preset('ideal')).record(np.array([0.0, 1.0]), "
            "np.full((2, 4, 4), 0.5), 0.0, 10); from spikepingpong.physics import DEFAULT, BallState, simulate; "
            "r = simulate(BallState([0, 0, 0.3], [1, -2, 1], [0, 0, 0]), DEFAULT, 0.5); "
            "print(_jit.CACHING, int(s.sum()))")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(blocker / "cache")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "80"]  # no cache; radiance 0.5 fires every other tick: 16 x 5


def test_tick_integrals_are_exact():
    times = np.array([0.0, 1.3e-4, 2.0e-4, 4.1e-4])
    samples = np.random.default_rng(5).random((4, 1, 1))
    got = tick_integrals(times, samples, 1e-5, 5e-5, 8)[:, 0, 0]
    fine = np.linspace(1e-5, 1e-5 + 8 * 5e-5, 80_001)
    r = np.interp(fine, times, samples[:, 0, 0])
    want = [np.trapezoid(r[k * 10_000:(k + 1) * 10_000 + 1], fine[k * 10_000:(k + 1) * 10_000 + 1]) / 5e-5
            for k in range(8)]
    np.testing.assert_allclose(got, want, atol=1e-9)


@pytest.mark.parametrize("a", [0.3, 0.17, 0.5, 0.9])
def test_constant_input_fires_at_rate_a_over_theta(a):
    sensor = SpikeSensor(1, 1, preset("ideal"))
    spikes = sensor.record(np.array([0.0, 1.0]), np.full((2, 1, 1), a), 0.0, 2000)[:, 0, 0]
    assert spikes.mean() == pytest.approx(a, abs=1e-3)
    gaps = set(np.diff(np.flatnonzero(spikes)).tolist())
    assert gaps <= {int(np.floor(1 / a)), int(np.ceil(1 / a))}


def test_noisy_preset_has_scsims_statistics():
    sensor = SpikeSensor(100, 100, preset("noisy"), rng=6)
    assert np.std(sensor.theta) / np.mean(sensor.theta) == pytest.approx(0.045, rel=0.1)
    assert np.std(sensor.gain) == pytest.approx(0.058, rel=0.1)
    dark = sensor.record(np.array([0.0, 1.0]), np.zeros((2, 100, 100)), 0.0, 4000)  # 0.2 s in the dark
    assert dark.sum(0).mean() / 0.2 == pytest.approx(94.0, rel=0.1)


def test_bayer_mosaic_and_demosaic():
    rgb = np.broadcast_to(np.array([0.2, 0.5, 0.8]), (6, 8, 3))
    raw = mosaic(rgb)
    assert raw[0, 0] == 0.8 and raw[0, 1] == 0.5 and raw[1, 0] == 0.5 and raw[1, 1] == 0.2  # b g / g r
    np.testing.assert_allclose(demosaic(raw), rgb, atol=1e-9)
    got = demosaic(raw.astype(np.float32))  # float32 in, float32 through OpenCV and out
    assert got.dtype == np.float32 and demosaic(raw).dtype == np.float64
    np.testing.assert_allclose(got, rgb, atol=1e-6)


@pytest.mark.parametrize("dtype", [bool, np.uint8])
def test_sliding_tfp_frames_equal_tfp_at_each_tick(dtype):
    """The measurement's frames, each window's counts from the one before, are tfp's values exactly, the
    windows clipped at the recording's ends included; ticks out of order are refused."""
    from spikepingpong.spike.reconstruct import TfpFrames

    spikes = (np.random.default_rng(2).random((41, 7, 9)) < 0.3).astype(dtype)
    ticks = [0, 3, 4, 10, 11, 25, 38, 40]
    frames = TfpFrames(spikes, ticks, 5)
    for t in ticks:
        np.testing.assert_array_equal(frames(t), tfp(spikes, t, 5))
        np.testing.assert_array_equal(frames(t, np.float32), tfp(spikes, t, 5).astype(np.float32))
    with pytest.raises(ValueError, match="increasing"):
        TfpFrames(spikes, [4, 3], 5)


def test_reconstructions_of_a_constant_scene():
    spikes = SpikeSensor(2, 2, preset("ideal")).record(np.array([0.0, 1.0]), np.full((2, 2, 2), 0.25), 0.0, 200)
    np.testing.assert_allclose(tfp(spikes, 100, 40), 255 * 0.25, atol=255 / 81)
    np.testing.assert_allclose(tfi(spikes, 100), 255 * 0.25)


def test_nothing_to_measure_is_reported_not_guessed():
    grey = SpikeSensor(64, 64, preset("noisy", bayer=True), rng=0).record(
        np.array([0.0, 1.0]), np.full((2, 64, 64, 3), 0.6), 0.0, 60)
    m = measure_contact(grey, 1500.0, (32.0, 32.0))
    assert not m.ok and "paddle" in m.reason and np.all(np.isnan(m.offset_mm))


@pytest.mark.slow
def test_contact_measurement_accuracy_on_noisy_recordings():
    """The issue's figure is from `bench spike` (500 contacts); CI checks 30 with the same threshold."""
    from spikepingpong.spike.contacts import evaluate

    r = evaluate(30, seed=11)
    assert r["measured"] >= 28
    assert max(r["mae_mm"]) <= 2.0


def test_only_the_frames_the_pose_is_taken_from_are_analysed_whole(monkeypatch):
    """Every frame is searched for the blade and the ball (the track that times the contact), but the blade's
    outline to the sub-pixel edge and the handle only on the frames nearest the contact that the pose and the
    paddle's axes are taken from; the offset is the one a whole analysis of those frames gives."""
    import spikepingpong.spike.measure as M
    from spikepingpong.spike.contacts import random_contact, record

    rng = np.random.default_rng(3)
    contact, cam = random_contact(rng)
    spikes = record(contact, cam, preset("noisy", bayer=True), int(rng.integers(2**32)))
    searched, whole = [], []
    real_bb, real_whole = M._blade_and_ball, M.analyse_frame
    monkeypatch.setattr(M, "_blade_and_ball", lambda rgb, cfg: searched.append(1) or real_bb(rgb, cfg))
    monkeypatch.setattr(M, "analyse_frame", lambda rgb, tick, cfg: whole.append(tick) or real_whole(rgb, tick, cfg))
    m = M.measure_contact(spikes, cam.f, (cam.cx, cam.cy))
    assert m.ok and np.max(np.abs(m.offset_mm - contact.offset_mm)) < 1.5
    cfg = M.MeasureConfig()
    frames = len(range(cfg.half_window, spikes.shape[0] - cfg.half_window, cfg.step))
    assert m.frames >= frames - 2 and len(searched) >= frames  # (each whole analysis searches its frame again)
    assert 3 <= len(whole) <= 5 and all(abs(t - m.contact_tick) <= 3 * cfg.step for t in whole)


def test_the_float32_reconstruction_measures_what_the_float64_one_does():
    """The frames reconstructed in float32 (the default) give the offsets float64 frames give, to a thousandth
    of a millimetre, and the same failures."""
    from spikepingpong.spike.contacts import random_contact, record
    from spikepingpong.spike.measure import MeasureConfig

    assert MeasureConfig().float32
    rng = np.random.default_rng(20719)
    for _ in range(4):
        contact, cam = random_contact(rng)
        spikes = record(contact, cam, preset("noisy", bayer=True), int(rng.integers(2**32)))
        a = measure_contact(spikes, cam.f, (cam.cx, cam.cy), config=MeasureConfig(float32=False))
        b = measure_contact(spikes, cam.f, (cam.cx, cam.cy))
        assert a.ok and b.ok and a.frames == b.frames
        np.testing.assert_allclose(b.offset_mm, a.offset_mm, atol=1e-3)
        assert abs(b.contact_tick - a.contact_tick) < 1e-3
    grey = SpikeSensor(64, 64, preset("noisy", bayer=True), rng=0).record(
        np.array([0.0, 1.0]), np.full((2, 64, 64, 3), 0.6), 0.0, 60)
    assert measure_contact(grey, 1500.0, (32.0, 32.0)).reason == measure_contact(
        grey, 1500.0, (32.0, 32.0), config=MeasureConfig(float32=False)).reason


def test_the_largest_component_with_16_bit_labels_is_the_32_bit_one():
    """Blade and handle masks take 16-bit component labels, which cannot overflow at these sizes: the same
    component (and the same "none") as 32-bit labels on random masks and on the worst case, isolated pixels."""
    from spikepingpong.spike.measure import _largest

    rng = np.random.default_rng(20726)
    masks = [(rng.random((256, 256)) < rng.uniform(0.05, 0.7)).astype(np.uint8) for _ in range(20)]
    worst = np.zeros((256, 256), np.uint8)
    worst[::2, ::2] = 1
    worst[100:140, 100:150] = 1
    for mask in [*masks, worst, np.zeros((256, 256), np.uint8)]:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        got = _largest(mask)
        if n <= 1:
            assert got is None
            continue
        want = (lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
        np.testing.assert_array_equal(got, want)


def _two_segment_reference(t, y, blur):
    """The two-segment search with lstsq at every candidate break: the reference."""
    best = None
    lo, hi = t[0] + blur, t[-1] - blur
    if hi <= lo:
        lo, hi = t[1], t[-2]
    span = hi - lo
    for coarse in (True, False):
        if coarse:
            grid = np.linspace(lo, hi, 80)
        elif best is not None:
            grid = np.linspace(max(lo, best[0] - span / 40), min(hi, best[0] + span / 40), 40)
        else:
            break
        for tau in grid:
            keep = np.abs(t - tau) >= blur
            tk = t[keep]
            if (tk < tau).sum() < 2 or (tk > tau).sum() < 2:
                continue
            A = np.c_[np.ones_like(tk), np.minimum(tk - tau, 0.0), np.maximum(tk - tau, 0.0)]
            coef, *_ = np.linalg.lstsq(A, y[keep], rcond=None)
            res = float(((A @ coef - y[keep]) ** 2).mean())
            if best is None or res < best[1]:
                best = (tau, res, coef)
    if best is None:
        return None
    tau, res, coef = best
    return tau, coef[0], coef[1], coef[2], float(np.sqrt(res))


def test_the_compiled_two_segment_search_finds_lstsqs_break():
    """The contact's break, searched with each candidate line in closed form, is the one lstsq at every
    candidate finds, with lstsq's line there; too few frames on a side is refused as before."""
    from spikepingpong.spike.measure import _two_segment_fit

    rng = np.random.default_rng(20724)
    for _ in range(60):
        n = int(rng.integers(8, 50))
        t = np.sort(rng.choice(np.arange(8.0, 140.0, 2.0), n, replace=False))
        tau0 = rng.uniform(t[2], t[-3])
        y = (rng.normal(0, 1, 2) + np.where((t < tau0)[:, None], rng.normal(0, 2, 2) * (t - tau0)[:, None],
                                            rng.normal(0, 2, 2) * (t - tau0)[:, None]) + rng.normal(0, 0.5, (n, 2)))
        want = _two_segment_reference(t, y, 9.0)
        if want is None:
            with pytest.raises(ValueError, match="too few"):
                _two_segment_fit(t, y, 9.0)
            continue
        got = _two_segment_fit(t, y, 9.0)
        assert got[0] == want[0]
        for a, b in zip(got[1:], want[1:], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_cli_simulate_and_measure(tmp_path, capsys):
    out = tmp_path / "c.dat"
    assert main(["spike", "simulate-contact", "--out", str(out), "--seed", "4"]) == 0
    truth = json.loads(out.with_suffix(".json").read_text())
    capsys.readouterr()
    # the geometry and the intrinsics come from the sidecar simulate-contact wrote: nothing to type
    rc = main(["spike", "measure", str(out), "--json"])
    got = json.loads(capsys.readouterr().out)
    assert rc == 0 and got["ok"]
    assert got["intrinsics"] == {"f_px": truth["f_px"], "principal_px": truth["principal_px"]}
    np.testing.assert_allclose(got["offset_mm"], truth["truth_offset_mm"], atol=3.0)
    assert abs(got["contact_tick"] - truth["contact_tick"]) < 3


def test_cli_errors_are_one_line(tmp_path, capsys):
    (tmp_path / "x.dat").write_bytes(b"\x00" * 10)
    # a size that is not whole frames is refused, unless asked for
    assert main(["spike", "info", str(tmp_path / "x.dat"), "--height", "8", "--width", "8"]) == 2
    assert main(["spike", "info", str(tmp_path / "x.dat"), "--height", "8", "--width", "8", "--allow-partial"]) == 0
    assert main(["spike", "info", str(tmp_path / "nope.dat"), "--height", "8", "--width", "8"]) == 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["spike", "info", str(tmp_path / "x.dat"), "--height", "64", "--width", "64"]) == 2
    err = capsys.readouterr().err
    assert "not a whole number" in err and "--allow-partial" in err and "trailing bytes" in err
    assert "no such spike recording" in err and "less than one" in err


def test_cli_refuses_nonsense_spike_arguments(tmp_path, capsys):
    import cv2

    png = tmp_path / "img.dat"  # an image renamed .dat
    ok, buf = cv2.imencode(".png", np.zeros((40, 40), np.uint8))
    png.write_bytes(buf.tobytes())
    dat = tmp_path / "ok.dat"
    dat.write_bytes(b"\x00" * 8 * 20)
    cases = [(["spike", "info", str(png), "--height", "8", "--width", "8"], "PNG image"),
             (["spike", "info", str(dat), "--height", "8", "--width", "8", "--rate", "-5"], "--rate"),
             (["spike", "info", str(dat), "--height", "8", "--width", "8", "--rate", "0"], "--rate"),
             (["spike", "view", str(dat), "--height", "8", "--width", "8", "--count", "-1", "--out",
               str(tmp_path / "v")], "--count"),
             (["spike", "reconstruct", str(dat), "--height", "8", "--width", "8", "--half", "-3", "--out",
               str(tmp_path / "r.png")], "--half"),
             (["spike", "reconstruct", str(dat), "--height", "8", "--width", "8", "--out", str(tmp_path / "r.txt")],
              "expected a name ending in"),
             (["spike", "info", str(dat)], "give --height and --width")]
    for argv, says in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert says in err, (argv, err)
    assert not (tmp_path / "v").exists() and not (tmp_path / "r.txt").exists()
    # the extension says the format: a .jpg is a JPEG, and missing folders are made
    out = tmp_path / "new" / "sub" / "r.jpg"
    assert main(["spike", "reconstruct", str(dat), "--height", "8", "--width", "8", "--out", str(out)]) == 0
    assert out.read_bytes()[:3] == b"\xff\xd8\xff"



@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64])
def test_compiled_colour_labels_equal_the_numpy_reference(dtype):
    from spikepingpong.spike.measure import MeasureConfig, _labels, _labels_reference

    cfg = MeasureConfig()
    rng = np.random.default_rng(3)
    # pixels near every reference colour and near the tolerance's edge, and noise
    refs = np.array([cfg.paddle_rgb, cfg.ball_rgb, cfg.handle_rgb], float)
    base = refs[rng.integers(0, 3, (120, 90))] + rng.choice([-46.0, -45.0, -44.5, 0.0, 30.0, 45.0], (120, 90, 3))
    img = np.clip(base, 0, 255).astype(dtype)
    if dtype != np.uint8:
        img[::7, ::5, 1] = np.nan  # a broken pixel: no colour
    a, b = _labels_reference(img, cfg), _labels(img, cfg)
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert sum(int(a[k].sum()) for k in a) > 1000  # the case is not empty


def _radiance_numpy(renderer, contact, t):
    """The contact scene's radiance in plain numpy, array by array (the formulation the compiled kernel
    replaced): the reference it is held to."""
    from spikepingpong import constants as C
    from spikepingpong.spike import scene as S

    d, o = renderer.d, renderer.o
    c = contact.paddle_centre_at(t)
    R = contact.rotation
    n = R[:, 2]
    dn = d @ n
    s = ((c - o) @ n) / np.where(np.abs(dn) > 1e-12, dn, 1e-12)
    qx = s * (d @ R[:, 0]) + (o - c) @ R[:, 0]
    qy = s * (d @ R[:, 1]) + (o - c) @ R[:, 1]
    m_per_px = np.abs(s) * np.linalg.norm(d, axis=-1) / renderer.cam.f

    def cover(x):
        return np.clip(0.5 - x, 0.0, 1.0)

    blade = cover((np.hypot(qx, qy) - C.PADDLE_RADIUS) / m_per_px)
    hx = (np.abs(qx) - S.HANDLE_WIDTH / 2) / m_per_px
    hy_lo = (C.PADDLE_RADIUS * 0.9 - qy) / m_per_px
    hy_hi = (qy - (C.PADDLE_RADIUS + S.HANDLE_LENGTH)) / m_per_px
    handle = cover(np.maximum(np.maximum(hx, hy_lo), hy_hi)) * (1.0 - blade)
    T = np.linalg.inv(renderer.cam.T_world_cam)
    bc = T[:3, :3] @ contact.ball_at(t) + T[:3, 3]
    f, cx, cy = renderer.cam.f, renderer.cam.cx, renderer.cam.cy
    v, u = np.mgrid[0:renderer.cam.height, 0:renderer.cam.width]
    ball = cover(np.hypot(u - (f * bc[0] / bc[2] + cx), v - (f * bc[1] / bc[2] + cy)) - f * C.BALL_RADIUS / bc[2])
    wall = np.array(S.WALL_RGB) / 255.0
    out = wall + blade[..., None] * (np.array(S.PADDLE_RGB) / 255.0 - wall)
    out += handle[..., None] * (np.array(S.HANDLE_RGB) / 255.0 - wall)
    out += ball[..., None] * (np.array(S.BALL_RGB) / 255.0 - out)
    return out


def test_compiled_contact_scene_equals_the_numpy_formulation():
    from spikepingpong.spike.contacts import random_contact
    from spikepingpong.spike.scene import Renderer

    rng = np.random.default_rng(5)
    for _ in range(3):
        contact, cam = random_contact(rng)
        renderer = Renderer(cam)
        for t in (-2e-3, 0.0, 1.5e-3):
            got = renderer.radiance(contact, contact.t_contact + t)
            want = _radiance_numpy(renderer, contact, contact.t_contact + t)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
            assert 0.02 < np.mean(np.abs(want - want[0, 0]) > 0.05) < 0.9  # the paddle is in the picture
        out = np.full((cam.height, cam.width, 3), np.nan)
        assert renderer.radiance(contact, contact.t_contact, out=out) is out and np.all(np.isfinite(out))
        with pytest.raises(ValueError, match="C-contiguous float64"):
            renderer.radiance(contact, contact.t_contact, out=np.empty((cam.height, cam.width, 3), np.float32))


def test_the_boxed_contact_scene_equals_the_formula_at_every_pixel():
    """The renderer evaluates its formula only inside the paddle's and the ball's boxes and writes the wall
    elsewhere: the same values, bit for bit, as the formula everywhere, on random contacts and views (the
    paddle off the region's edge, the ball leaving it), with far fewer pixels computed."""
    from spikepingpong.spike.contacts import random_contact
    from spikepingpong.spike.scene import PinholeCamera, Renderer

    rng = np.random.default_rng(20717)
    shares = []
    for k in range(25):
        contact, cam = random_contact(rng)
        if k % 5 == 4:  # the region of interest moved off the contact: the paddle cut by its edge
            cam = PinholeCamera(cam.f, cam.cx + rng.uniform(-150, 150), cam.cy + rng.uniform(-150, 150), cam.height,
                                cam.width, cam.T_world_cam)
        renderer = Renderer(cam)
        for t in (-4e-3, -0.7e-3, 0.0, 2.5e-3, 40e-3):  # 40 ms on: the ball far out of the region
            got = renderer.radiance(contact, contact.t_contact + t)
            want = renderer.radiance(contact, contact.t_contact + t, boxed=False)
            assert np.array_equal(got, want), (k, t)
        box = renderer._boxes(contact.centre, contact.rotation, np.array([0.0, 0.0, -np.inf]))
        inside = np.zeros((cam.height, cam.width), bool)
        for i0, i1, j0, j1 in box:
            inside[i0:i1, j0:j1] = True
        shares.append(inside.mean())
        assert np.all(box[2] == 0)  # no ball in the picture: no ball box
    assert np.median(shares) < 0.5  # most of the region is the wall, not computed


def _subpixel_edge_loop(rgb, blade, filled, pts, centre):
    """The sub-pixel edge, point by point over the whole frame's alpha: the reference."""
    from spikepingpong.spike.measure import KERNEL5

    inner = cv2.erode(blade, KERNEL5)
    outside = cv2.dilate(filled, np.ones((15, 15), np.uint8)).astype(bool)
    ring = outside & ~cv2.dilate(filled, np.ones((7, 7), np.uint8)).astype(bool)
    p_col = np.median(rgb[inner.astype(bool)], axis=0)
    bg = np.median(rgb[ring], axis=0)
    span = p_col - bg
    alpha = (((rgb - bg) @ span) / (span @ span)).astype(np.float32)
    u = pts - centre
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    steps = np.linspace(-3.0, 3.0, 25)
    xs = (pts[:, None, 0] + steps[None] * u[:, None, 0]).astype(np.float32)
    ys = (pts[:, None, 1] + steps[None] * u[:, None, 1]).astype(np.float32)
    a = cv2.remap(alpha, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out = []
    for i in range(len(pts)):
        above = a[i] >= 0.5
        cross = np.flatnonzero(above[:-1] & ~above[1:])
        if cross.size:
            k = cross[0]
            f = (a[i, k] - 0.5) / (a[i, k] - a[i, k + 1])
            out.append(pts[i] + (steps[k] + f * (steps[k + 1] - steps[k])) * u[i])
    return np.array(out)


@pytest.mark.parametrize("centre", [(64.3, 60.7), (30.2, 33.9), (110.6, 98.2)])  # inside; cut by a corner
def test_subpixel_edge_finds_a_blurred_discs_rim_as_the_pointwise_search_does(centre):
    from spikepingpong.spike.measure import _subpixel_edge

    h, w, radius = 128, 140, 40.0
    v, u = np.mgrid[0:h, 0:w]
    share = np.clip(radius + 0.5 - np.hypot(u - centre[0], v - centre[1]), 0.0, 1.0)  # anti-aliased disc
    blade_rgb, bg_rgb = np.array([65.0, 31.0, 31.0]), np.array([172.0, 176.0, 182.0])
    rgb = cv2.GaussianBlur(bg_rgb + share[..., None] * (blade_rgb - bg_rgb), (0, 0), 1.0)
    blade = (share > 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(blade, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(contours, key=cv2.contourArea)[:, 0, :].astype(float)
    got = _subpixel_edge(rgb, blade, blade.copy(), pts, np.array(centre))
    want = _subpixel_edge_loop(rgb, blade, blade.copy(), pts, np.array(centre))
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)  # (alpha's last float32 bit may differ)
    rim = (pts[:, 0] > 0) & (pts[:, 1] > 0) & (pts[:, 0] < w - 1) & (pts[:, 1] < h - 1)  # less the frame's cut
    r = np.hypot(got[:, 0] - centre[0], got[:, 1] - centre[1])
    inside = (got[:, 0] > 3) & (got[:, 1] > 3) & (got[:, 0] < w - 4) & (got[:, 1] < h - 4)  # away from the border
    assert len(got) >= 0.9 * rim.sum() and np.abs(r[inside] - radius).max() < 0.15


@pytest.mark.parametrize("normal", [(0.3, -0.2, -0.93), (0.95, 0.1, -0.29), (0.0, 0.0, -1.0)])
def test_the_circles_image_conic_holds_the_projected_rim_and_fits_back_to_the_disc(normal):
    from spikepingpong.spike.measure import _circle_conic, fit_disc_pose

    K = np.array([[1500.0, 0.0, 64.0], [0.0, 1500.0, 48.0], [0.0, 0.0, 1.0]])
    n = np.asarray(normal) / np.linalg.norm(normal)
    centre, radius = np.array([0.01, -0.005, 0.4]), 0.075
    a = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    phi = np.linspace(0.0, 2 * np.pi, 40, endpoint=False)
    rim = centre + radius * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    uv = (K @ rim.T).T
    uv = uv[:, :2] / uv[:, 2:]
    Q = _circle_conic(K, centre, n, radius)
    ph = np.c_[uv, np.ones(len(uv))]
    grad = 2.0 * np.hypot(*(ph @ Q)[:, :2].T)
    assert np.abs((ph @ Q * ph).sum(1) / grad).max() < 1e-9  # the rim lies on the conic (px)
    c, m, err = fit_disc_pose(uv, K, radius, centre * 1.02, n + np.array([0.05, -0.03, 0.0]))
    assert err < 1e-6 and np.allclose(c, centre, atol=1e-6) and abs(m @ n) > 1 - 1e-9
