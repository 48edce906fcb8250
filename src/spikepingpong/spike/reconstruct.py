"""Images from spikes: TFP (the window mean) and TFI (the inter-spike interval), and demosaicing.

Both return intensities on the 0-255 scale of the normalised radiance (a pixel that fires every tick
is 255). TFP averages 2 * half + 1 ticks: fewer ticks follow a fast ball, more lower the noise; near
contact a ball at 5 m/s moves ~0.25 mm a tick, so a half-window of 10 ticks (1 ms) blurs it ~5 mm
symmetrically about its position at the centre tick. TFI uses the single interval that contains t,
sharper in time but noisier (Zhu et al. 2019, "A retina-inspired sampling method").
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from spikepingpong._jit import njit
from spikepingpong.spike.sensor import BAYER_BGGR


def tfp(spikes: np.ndarray, t: int, half: int) -> np.ndarray:
    """Texture from playback: 255 x mean spike rate (H, W) over ticks [t - half, t + half]."""
    lo, hi = max(0, t - half), min(spikes.shape[0], t + half + 1)
    if hi <= lo:
        raise ValueError(f"tick {t} is outside the {spikes.shape[0]} recorded ticks")
    return 255.0 * spikes[lo:hi].mean(axis=0)


@njit(cache=True)
def _window_counts_kernel(spikes, los, his, out):
    """out[f] = the spikes of each pixel in ticks [los[f], his[f]): each window from the one before it, the
    ticks it gains added and those it loses taken away (los and his never decrease)."""
    T, H, W = spikes.shape
    lo, hi = 0, 0
    acc = np.zeros((H, W), np.int32)
    for f in range(los.shape[0]):
        while hi < his[f]:
            for i in range(H):
                for j in range(W):
                    acc[i, j] += spikes[hi, i, j]
            hi += 1
        while lo < los[f]:
            for i in range(H):
                for j in range(W):
                    acc[i, j] -= spikes[lo, i, j]
            lo += 1
        out[f] = acc


class TfpFrames:
    """`tfp` at increasing centre ticks of one recording, each window's counts from the last one's (one pass
    over the recording however many frames): the same values as `tfp` at each."""

    def __init__(self, spikes: np.ndarray, ticks, half: int):
        ticks = np.asarray(ticks, np.int64)
        if ticks.size and (np.any(np.diff(ticks) < 0) or ticks[0] < 0 or ticks[-1] >= spikes.shape[0]):
            raise ValueError(f"ticks: expected increasing ticks within the {spikes.shape[0]} recorded")
        self.los = np.maximum(ticks - half, 0)
        self.his = np.minimum(ticks + half + 1, spikes.shape[0])
        self.index = {int(t): k for k, t in enumerate(ticks)}
        raw = spikes.view(np.uint8) if spikes.dtype == np.bool_ else spikes
        self._counts = np.empty((len(ticks),) + spikes.shape[1:], np.int32)
        _window_counts_kernel(np.ascontiguousarray(raw), self.los, self.his, self._counts)

    def __call__(self, tick: int, dtype=np.float64) -> np.ndarray:
        """The frame at `tick`: tfp's values (float64), or those values rounded to float32."""
        k = self.index[int(tick)]
        out = 255.0 * (self._counts[k] / float(self.his[k] - self.los[k]))  # as tfp: 255 x the window's mean
        return out if dtype == np.float64 else out.astype(dtype)


def tfi(spikes: np.ndarray, t: int) -> np.ndarray:
    """Texture from interval: 255 / (ticks between the spikes around t) (H, W); 0 where no interval."""
    n = spikes.shape[0]
    if not 0 <= t < n:
        raise ValueError(f"tick {t} is outside the {n} recorded ticks")
    past = spikes[: t + 1]
    future = spikes[t + 1:]
    has_prev = past.any(axis=0)
    prev = t - np.argmax(past[::-1], axis=0)  # last spike at or before t
    has_next = future.any(axis=0)
    nxt = t + 1 + np.argmax(future, axis=0)  # first spike after t
    ok = has_prev & has_next
    out = np.zeros(spikes.shape[1:])
    out[ok] = 255.0 / (nxt[ok] - prev[ok])
    return out


@lru_cache(maxsize=8)
def _bayer_weights(h: int, w: int, dtype: str = "float64") -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Per channel of a bggr (h, w) image: its pixel mask and the kernel's sum over it (read-only), in `dtype`."""
    import cv2

    ch = np.tile(BAYER_BGGR, ((h + 1) // 2, (w + 1) // 2))[:h, :w]
    out = []
    for c in range(3):
        m = (ch == c).astype(dtype)
        den = np.maximum(cv2.filter2D(m, -1, _DEMOSAIC_KERNEL, borderType=cv2.BORDER_REFLECT), 1e-12).astype(dtype)
        m.setflags(write=False)
        den.setflags(write=False)
        out.append((m, den))
    return tuple(out)


_DEMOSAIC_KERNEL = np.array([[0.25, 0.5, 0.25], [0.5, 1.0, 0.5], [0.25, 0.5, 0.25]])


def demosaic(raw: np.ndarray) -> np.ndarray:
    """Bilinear demosaicing of a bggr Bayer image (H, W) -> (H, W, 3) RGB (normalised convolution), in float32
    for a float32 image (OpenCV filters it about twice as fast), else in float64."""
    import cv2

    h, w = raw.shape
    dtype = np.float32 if raw.dtype == np.float32 else np.float64
    raw = np.asarray(raw, dtype)
    out = np.empty((h, w, 3), dtype)
    for c, (m, den) in enumerate(_bayer_weights(h, w, np.dtype(dtype).name)):
        num = cv2.filter2D(raw * m, -1, _DEMOSAIC_KERNEL, borderType=cv2.BORDER_REFLECT)
        out[..., c] = num / den
    return out


def psnr(image: np.ndarray, truth: np.ndarray, fit: bool = True) -> float:
    """PSNR (dB, peak 255) of an image against the truth; fit=True first maps the image onto the truth
    by least squares (gain and offset), since a reconstruction's brightness scale is arbitrary."""
    x = np.asarray(image, float).ravel()
    y = np.asarray(truth, float).ravel()
    if fit:
        A = np.c_[x, np.ones_like(x)]
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        x = A @ coef
    mse = float(np.mean((x - y) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)
