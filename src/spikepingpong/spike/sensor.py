"""A spike-camera sensor: per-pixel integrate-and-fire on linear radiance (DESIGN §5).

Units: radiance is normalised so that 1.0 fills one threshold per readout tick (the sensor's
saturation: a spike every tick). Each tick a pixel adds the exact integral of its radiance over the
tick (radiance is piecewise linear between the scene's sample times, so the integral is closed
form), fires when its accumulator reaches the threshold, and subtracts the threshold: at most one
spike per tick, the remainder carried over.

Presets: `ideal` (no noise, accumulators start at 0) and `noisy`, with SCSim's measured values
(threshold spread ~4.5 % and photo-response non-uniformity ~5.8 %, both fixed patterns; dark spikes
~94 Hz a pixel; photon shot noise, Gaussian-approximated), and random starting charge. Optional Bayer colour (bggr).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from spikepingpong._jit import njit, prange

BAYER_BGGR = np.array([[2, 1], [1, 0]])  # channel (0 R, 1 G, 2 B) at (row % 2, col % 2)
# A pixel fires when its charge reaches the threshold to within this relative tolerance: the tick
# integrals are differences of running sums, so a charge meant to be exactly theta can land 1e-15 short.
FIRE_TOLERANCE = 1e-9
_CHUNK_TICKS = 16


@dataclass(frozen=True)
class SensorConfig:
    """A spike sensor's readout and noise. rate_hz: 20 kHz (40 kHz optional)."""

    rate_hz: float = 20_000.0
    threshold: float = 1.0  # radiance-ticks per spike (1.0: radiance 1 fires every tick)
    threshold_spread: float = 0.0  # relative std of the per-pixel threshold (fixed pattern)
    prnu: float = 0.0  # relative std of the per-pixel gain (photo-response non-uniformity)
    dark_rate_hz: float = 0.0  # spikes per second a dark pixel fires
    shot_electrons: float = 0.0  # photo-electrons per threshold; 0 turns shot noise off
    random_start: bool = False  # accumulators start uniform in [0, threshold)
    bayer: bool = False

    def __post_init__(self) -> None:
        if self.rate_hz <= 0 or self.threshold <= 0:
            raise ValueError(f"rate_hz and threshold must be > 0, got {self.rate_hz}, {self.threshold}")
        for name in ("threshold_spread", "prnu", "dark_rate_hz", "shot_electrons"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")

    @property
    def tick(self) -> float:
        return 1.0 / self.rate_hz


# SCSim (Zhao et al., spike camera simulator) measured: threshold spread 4.5 %, PRNU 5.8 %,
# dark spikes 94 Hz per pixel. Shot noise from ~250 photo-electrons per threshold (a well of that
# size makes a mid-grey pixel's per-tick charge noisy by ~10 %).
PRESETS = {
    "ideal": SensorConfig(),
    "noisy": SensorConfig(threshold_spread=0.045, prnu=0.058, dark_rate_hz=94.0, shot_electrons=250.0,
                          random_start=True),
}


def preset(name: str, **changes) -> SensorConfig:
    try:
        return replace(PRESETS[name], **changes)
    except KeyError:
        raise ValueError(f"unknown sensor preset {name!r}; expected one of {sorted(PRESETS)}") from None


def mosaic(rgb: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) colour radiance -> (..., H, W) as seen through a bggr Bayer filter."""
    h, w = rgb.shape[-3], rgb.shape[-2]
    ch = np.tile(BAYER_BGGR, ((h + 1) // 2, (w + 1) // 2))[:h, :w]
    idx = np.broadcast_to(ch[..., None], rgb.shape[:-1] + (1,))
    return np.take_along_axis(rgb, idx, axis=-1)[..., 0]


class RadianceIntegral:
    """The running integral F(tau) of piecewise-linear radiance samples (K, H, W) at times (K,) s,
    held constant outside them; exact (closed form on each linear piece)."""

    def __init__(self, times: np.ndarray, samples: np.ndarray):
        times = np.asarray(times, float)
        if (times.ndim != 1 or times.size != samples.shape[0] or not np.all(np.isfinite(times))
                or np.any(np.diff(times) <= 0)):
            raise ValueError("times: expected strictly increasing sample times, one per sample")
        self.times, self.samples = times, samples
        seg = 0.5 * (samples[1:] + samples[:-1]) * np.diff(times)[:, None, None]
        self.cum = np.concatenate([np.zeros((1,) + samples.shape[1:]), np.cumsum(seg, axis=0)])

    def at(self, taus: np.ndarray) -> np.ndarray:
        """F at each time (n,) -> (n, H, W)."""
        times, samples, cum = self.times, self.samples, self.cum
        F = np.empty((len(taus),) + samples.shape[1:])
        k_of = np.clip(np.searchsorted(times, taus, side="right") - 1, 0, times.size - 1)
        before = taus < times[0]
        for k in np.unique(k_of):
            for held in (True, False):  # before the first sample (k == 0 only) the radiance is held too
                sel = np.flatnonzero((k_of == k) & (before == held))
                if sel.size == 0:
                    continue
                dt = (taus[sel] - times[k])[:, None, None]
                if k == times.size - 1 or held:  # outside the samples: held constant
                    F[sel] = cum[k] + dt * samples[k]
                    continue
                slope = (samples[k + 1] - samples[k]) / (times[k + 1] - times[k])
                F[sel] = cum[k] + dt * samples[k] + 0.5 * dt * dt * slope
        return F

    def ticks(self, t0: float, tick: float, n_ticks: int) -> np.ndarray:
        """Integrals (n_ticks, H, W) over [t0 + j tick, t0 + (j+1) tick], in radiance x ticks."""
        out = np.diff(self.at(t0 + tick * np.arange(n_ticks + 1)), axis=0)
        out /= tick
        return out


def tick_integrals(times: np.ndarray, samples: np.ndarray, t0: float, tick: float, n_ticks: int) -> np.ndarray:
    """Exact integrals (n_ticks, H, W) over [t0 + j tick, t0 + (j+1) tick] of the piecewise-linear
    radiance through `samples` (K, H, W) at `times` (K,) s, held constant outside them; in units of
    radiance x ticks (a radiance of 1 held over a tick integrates to 1)."""
    return RadianceIntegral(times, samples).ticks(t0, tick, n_ticks)


class SpikeSensor:
    """An H x W region of a spike sensor with its fixed-pattern noise drawn once from `rng`."""

    def __init__(self, height: int, width: int, config: SensorConfig | None = None,
                 rng: np.random.Generator | int | None = None):
        self.config = config or PRESETS["ideal"]
        self.shape = (int(height), int(width))
        self.rng = np.random.default_rng(rng)
        c = self.config
        self.theta = c.threshold * (1.0 + c.threshold_spread * self.rng.standard_normal(self.shape))
        self.theta = np.maximum(self.theta, 0.05 * c.threshold)
        self.gain = np.maximum(1.0 + c.prnu * self.rng.standard_normal(self.shape), 0.0)
        self.charge = (self.rng.uniform(0.0, 1.0, self.shape) * self.theta if c.random_start
                       else np.zeros(self.shape))

    def increments(self, integrals: np.ndarray) -> np.ndarray:
        """Charge added per tick (same shape as `integrals`): gain x radiance integral + dark charge,
        with photon shot noise (a Poisson count drawn in its Gaussian form, variance = mean: a
        mid-grey pixel collects ~25 electrons a tick, where the two agree)."""
        c = self.config
        mean = integrals * self.gain
        mean += c.dark_rate_hz * c.tick * c.threshold
        if c.shot_electrons > 0:
            e = c.shot_electrons / c.threshold
            noise = self.rng.standard_normal(mean.shape)
            noise *= np.sqrt(np.maximum(mean, 0.0) / e)
            mean += noise
            np.maximum(mean, 0.0, out=mean)
        return mean

    def fire(self, increments: np.ndarray) -> np.ndarray:
        """Integrate-and-fire over increments (n, H, W): spikes (n, H, W) bool; the charge carries on."""
        out = np.empty(increments.shape, bool)
        for j in range(increments.shape[0]):
            out[j] = self._fire_tick(increments[j])
        return out

    def _fire_tick(self, inc: np.ndarray) -> np.ndarray:
        self.charge += inc
        s = self.charge >= self.theta * (1.0 - FIRE_TOLERANCE)
        self.charge -= s * self.theta
        return s

    def _prepare(self, times: np.ndarray, radiance: np.ndarray) -> np.ndarray:
        if self.config.bayer:
            if radiance.shape[-1] != 3:
                raise ValueError("a Bayer sensor needs colour radiance (K, H, W, 3)")
            radiance = mosaic(radiance)
        if radiance.shape[1:] != self.shape:
            raise ValueError(f"radiance: expected (K, {self.shape[0]}, {self.shape[1]}), got {radiance.shape}")
        return radiance

    def record(self, times: np.ndarray, radiance: np.ndarray, t0: float, n_ticks: int) -> np.ndarray:
        """Spikes (n_ticks, H, W) from t0, for radiance samples (K, H, W), or (K, H, W, 3) with Bayer.

        The compiled kernel (numba, rows of pixels in parallel), reading the colour radiance through
        the Bayer pattern itself. Its tick integrals are the exact trapezoids of the piecewise-linear
        radiance, as `record_reference`'s, summed in another order (so a charge within rounding of
        its threshold may fire a tick apart); the shot noise, drawn per pixel and tick from a
        counter-based generator keyed by the sensor's own stream, has the same statistics but not the
        same values, and does not depend on the number of threads."""
        c = self.config
        times = np.asarray(times, float)
        if (times.ndim != 1 or times.size != radiance.shape[0] or not np.all(np.isfinite(times))
                or np.any(np.diff(times) <= 0)):
            raise ValueError("times: expected strictly increasing, finite sample times, one per sample")
        if c.bayer:
            if radiance.ndim != 4 or radiance.shape[-1] != 3:
                raise ValueError("a Bayer sensor needs colour radiance (K, H, W, 3)")
            rgb = np.ascontiguousarray(radiance, dtype=np.float64)
        else:
            if radiance.ndim != 3:
                raise ValueError(f"a sensor without a Bayer filter needs grey radiance (K, H, W), got {radiance.shape}")
            rgb = np.ascontiguousarray(np.asarray(radiance, np.float64)[..., None])  # one channel
        if rgb.shape[1:3] != self.shape:
            raise ValueError(f"radiance: expected (K, {self.shape[0]}, {self.shape[1]}, ...), got {radiance.shape}")
        h, w = self.shape
        channel = (np.tile(BAYER_BGGR, ((h + 1) // 2, (w + 1) // 2))[:h, :w] if c.bayer
                   else np.zeros(self.shape, np.int64))
        out = np.empty((n_ticks,) + self.shape, np.bool_)
        seed = np.uint64(self.rng.integers(0, 2**63)) if c.shot_electrons > 0 else np.uint64(0)
        e = c.shot_electrons / c.threshold if c.shot_electrons > 0 else 0.0
        _record_kernel(times, rgb, np.ascontiguousarray(channel, np.int64), float(t0), c.tick, int(n_ticks),
                       self.gain, self.theta, self.charge, c.dark_rate_hz * c.tick * c.threshold, e, seed, out)
        return out

    def record_reference(self, times: np.ndarray, radiance: np.ndarray, t0: float, n_ticks: int) -> np.ndarray:
        """`record` in plain numpy, a few ticks at a time (the obviously correct reference)."""
        radiance = self._prepare(times, radiance)
        integral = RadianceIntegral(times, radiance)
        tick = self.config.tick
        out = np.empty((n_ticks,) + self.shape, bool)
        for j0 in range(0, n_ticks, _CHUNK_TICKS):  # a few ticks at a time: the working set stays small
            n = min(_CHUNK_TICKS, n_ticks - j0)
            integrals = integral.ticks(t0 + j0 * tick, tick, n)
            for j in range(n):
                out[j0 + j] = self._fire_tick(self.increments(integrals[j]))
        return out


@njit(inline="always")
def _fraction(times, p, tau):
    if p == 0 or p >= times.size:
        return 0.0
    return (tau - times[p - 1]) / (times[p] - times[p - 1])


@njit(inline="always")
def _radiance_row(mono, p, w, r):
    """r[j] <- row pixel j's radiance at a time with p sample times at or before it, a fraction w of the
    way from sample p - 1 to sample p (held constant outside the samples); mono (K, W)."""
    K, W = mono.shape
    if p == 0 or p >= K:
        q = 0 if p == 0 else K - 1
        for j in range(W):
            r[j] = mono[q, j]
    else:
        for j in range(W):
            r[j] = mono[p - 1, j] + w * (mono[p, j] - mono[p - 1, j])


@njit(inline="always")
def _normal(seed, pixel, tick):
    """A standard normal deviate keyed by (seed, pixel, tick), cheaply: one splitmix64 hash split into
    four 16-bit uniforms, summed (Irwin-Hall: mean 0 and variance 1 after scaling, tails cut at
    +-3.46 sigma; the shot noise it stands for is itself a Gaussian approximation of a Poisson count)."""
    z = (seed ^ (np.uint64(pixel) * np.uint64(0x9E3779B97F4A7C15))
         ^ (np.uint64(tick) * np.uint64(0xD1B54A32D192ED03))) + np.uint64(0x9E3779B97F4A7C15)
    x = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    x = x ^ (x >> np.uint64(31))
    m = np.uint64(0xFFFF)
    # each 16-bit part through int64: a signed conversion is one instruction, an unsigned one a branchy
    # sequence (no AVX-512 here), and the values (< 2^16) are the same either way
    total = (float(np.int64(x & m)) + float(np.int64((x >> np.uint64(16)) & m))
             + float(np.int64((x >> np.uint64(32)) & m)) + float(np.int64(x >> np.uint64(48))))
    # four uniforms on (0, 1), each (u + 0.5) / 65536: their sum has mean 2 and variance 4 / 12
    return ((total + 2.0) * (1.0 / 65536.0) - 2.0) * 1.7320508075688772


@njit(parallel=True, error_model="numpy")  # numpy's rules for / 0: no per-division check in the loop
def _record_kernel(times, rgb, channel, t0, tick, n_ticks, gain, theta, charge, dark, e, seed, out):
    """Integrate-and-fire every pixel over n_ticks (SpikeSensor.record); charge (H, W) carries on.
    Rows in parallel. A row's radiance is first read through its filter pattern into one contiguous
    (K, W) block; then tick by tick, each pass runs along the row (the memory order): the exact
    trapezoid over each piece of the radiance inside the tick (the pieces are the same for every
    pixel: the sample times are), in ticks, then the charge and the spikes."""
    H, W = gain.shape
    K = times.size
    tol = 1.0 - FIRE_TOLERANCE
    inv_tick = 1.0 / tick
    for i in prange(H):
        a = charge[i].copy()
        mono = np.empty((K, W))
        for q in range(K):
            for j in range(W):
                mono[q, j] = rgb[q, i, j, channel[i, j]]
        r_lo = np.empty(W)
        r_b = np.empty(W)
        total = np.empty(W)
        g_row = gain[i]
        th_row = theta[i]
        p = 0  # sample times <= the tick's start
        while p < K and times[p] <= t0:
            p += 1
        _radiance_row(mono, p, _fraction(times, p, t0), r_lo)
        for m in range(n_ticks):
            ta = t0 + m * tick
            tb = t0 + (m + 1) * tick
            total[:] = 0.0
            t_lo = ta
            while p < K and times[p] <= tb:  # the sample times inside this tick split it into pieces
                d = times[p] - t_lo
                for j in range(W):
                    r_s = mono[p, j]
                    total[j] += 0.5 * (r_lo[j] + r_s) * d
                    r_lo[j] = r_s
                t_lo = times[p]
                p += 1
            _radiance_row(mono, p, _fraction(times, p, tb), r_b)
            d = tb - t_lo
            for j in range(W):
                total[j] += 0.5 * (r_lo[j] + r_b[j]) * d
                r_lo[j] = r_b[j]
            for j in range(W):
                mean = total[j] * inv_tick * g_row[j] + dark
                if e > 0:
                    mean += _normal(seed, i * W + j, m) * math.sqrt(max(mean, 0.0) / e)
                    mean = max(mean, 0.0)
                a[j] += mean
                fired = a[j] >= th_row[j] * tol
                out[m, i, j] = fired
                if fired:
                    a[j] -= th_row[j]
        charge[i] = a
