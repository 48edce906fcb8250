"""Camera images in recorded episodes: downscaled colour frames, JPEG-compressed, one per frame row.

A dataset's rows are EGM cycles (250 Hz) and the camera runs at 60 Hz, so a row holds the latest frame
that had arrived by its time (what the controller could have seen), and a row before the first frame
holds a black image. `ImageColumn` keeps each distinct frame once (its JPEG) and, per row, which frame
it shows; on disk every row carries its image as LeRobot's `image` feature expects (an Arrow struct
{bytes, path}), and Parquet's dictionary encoding stores each distinct JPEG once.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

IMAGE_KEY = "observation.images.camera"
IMAGE_NAMES = ["height", "width", "channels"]  # LeRobot reads the channel position from names[2]
DEFAULT_IMAGE_SIZE = (160, 120)  # (width, height) px: the 640 x 480 colour image downscaled 4x
JPEG_QUALITY = 90
QUANTILE_PIXELS = 400_000  # pixels an episode's image quantiles are taken over, at most (mean and std use all)


def encode(bgr: np.ndarray, size: tuple[int, int]) -> bytes:
    """One colour frame (H, W, 3) uint8 in OpenCV's BGR order, resized to size = (width, height), as JPEG."""
    a = np.asarray(bgr)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8 or a.size == 0:
        raise ValueError(f"image: expected an (H, W, 3) uint8 colour image, got {a.shape} {a.dtype}")
    small = a if (a.shape[1], a.shape[0]) == tuple(size) else cv2.resize(a, tuple(size), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("image: JPEG encoding failed")
    return buf.tobytes()


def decode(data: bytes) -> np.ndarray:
    """A JPEG (or PNG) as an (H, W, 3) uint8 image in RGB order."""
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("image: the bytes are not an image that decodes")
    return bgr[:, :, ::-1].copy()


def black(size: tuple[int, int]) -> bytes:
    return encode(np.zeros((size[1], size[0], 3), np.uint8), size)


def validate_size(size) -> tuple[int, int]:
    w, h = (int(x) for x in size)
    if not (16 <= w <= 1920 and 16 <= h <= 1080):
        raise ValueError(f"image size: expected width 16..1920 and height 16..1080 px, got {w} x {h}")
    return w, h


@dataclass
class ImageColumn:
    """One episode's images: `images` the distinct JPEGs, `index` (T,) the one each row shows."""

    images: list[bytes]
    index: np.ndarray
    size: tuple[int, int]  # (width, height) px

    def __post_init__(self) -> None:
        self.index = np.asarray(self.index, np.int64)
        if self.index.ndim != 1 or (len(self.index) and not 0 <= self.index.min() <= self.index.max()
                                    < len(self.images)):
            raise ValueError(f"image column: row indices must lie in 0..{len(self.images) - 1}")

    def __len__(self) -> int:
        return len(self.index)

    @property
    def shape(self) -> list[int]:
        return [self.size[1], self.size[0], 3]

    def row_bytes(self) -> list[bytes]:
        return [self.images[i] for i in self.index]

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """Plain arrays (no pickles) for an .npz: the JPEGs concatenated, their offsets, the rows."""
        offsets = np.cumsum([0] + [len(b) for b in self.images]).astype(np.int64)
        return {f"{prefix}/data": np.frombuffer(b"".join(self.images), np.uint8), f"{prefix}/offsets": offsets,
                f"{prefix}/index": self.index, f"{prefix}/size": np.asarray(self.size, np.int64)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str) -> ImageColumn:
        data, offsets = arrays[f"{prefix}/data"].tobytes(), arrays[f"{prefix}/offsets"]
        images = [data[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
        w, h = (int(x) for x in arrays[f"{prefix}/size"])
        return cls(images, arrays[f"{prefix}/index"], (w, h))

    def channel_sums(self) -> dict[str, np.ndarray]:
        """Per-channel (RGB) pixel statistics over the rows, in 0..255: each distinct image decoded once
        and weighted by the rows that show it. Keys: n (pixels), sum, sq, min, max, images (rows), and the
        count-weighted quantiles' numerators q01..q99 (the episode's per-channel quantiles times n)."""
        from spikepingpong.data.dataset import QUANTILES

        rows = np.bincount(self.index, minlength=len(self.images)).astype(float)
        used = [i for i in range(len(self.images)) if rows[i] > 0]
        px = [decode(self.images[i]).reshape(-1, 3).astype(float) for i in used]
        n = np.zeros(3)
        s = {"n": n, "sum": np.zeros(3), "sq": np.zeros(3), "min": np.full(3, np.inf), "max": np.full(3, -np.inf)}
        for w, p in zip(rows[used], px, strict=True):
            s["n"] = s["n"] + w * len(p)
            s["sum"] = s["sum"] + w * p.sum(0)
            s["sq"] = s["sq"] + w * (p * p).sum(0)
            s["min"] = np.minimum(s["min"], p.min(0))
            s["max"] = np.maximum(s["max"], p.max(0))
        if used:
            # the episode's quantiles over its rows' pixels: every distinct image's values with its rows' weight,
            # each image subsampled to at most QUANTILE_PIXELS / images values (the memory stays bounded)
            step = max(1, int(np.ceil(sum(len(p) for p in px) / QUANTILE_PIXELS)))
            values = np.concatenate([p[::step] for p in px])
            weights = np.concatenate([np.full(len(p[::step]), w) for w, p in zip(rows[used], px, strict=True)])
            for q, level in QUANTILES.items():
                qs = np.array([_weighted_quantile(values[:, c], weights, level) for c in range(3)])
                s[q] = s["n"] * qs
        else:
            s.update({q: np.zeros(3) for q in QUANTILES})
        s["images"] = np.full(3, float(len(self.index)))
        return s


def _weighted_quantile(x: np.ndarray, w: np.ndarray, level: float) -> float:
    order = np.argsort(x, kind="stable")
    x, w = x[order], w[order]
    c = np.cumsum(w)
    return float(x[min(int(np.searchsorted(c, level * c[-1])), len(x) - 1)])


class FrameImages:
    """The episode loop's recorder of every camera frame the controller was handed, as JPEGs in the order
    of the controller's frame records (`EpisodeRun.images`)."""

    def __init__(self, size: tuple[int, int]):
        self.size = validate_size(size)
        self.jpegs: list[bytes] = []

    def add(self, bgr: np.ndarray) -> None:
        self.jpegs.append(encode(bgr, self.size))
