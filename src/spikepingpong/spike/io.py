"""The spike-camera `.dat` format: a memory-mapped, block-decoding reader and an atomic writer.

Layout (DESIGN §5; the Spike-Zoo sample, chenkang455/Spike-Zoo): no header; frames back to back,
H*W/8 bytes each; pixel p = r*W + c lives in byte p // 8 at bit p % 8 (LSB first); the image is
stored upside down (rows are flipped on read and on write). Real 1000x1000 raw streams of the
Spike M1K40 carry 12 header bits after each 500-pixel half-row: 64 bytes a half-row, 128,000 bytes
a frame ("raw1000").

Reading never builds a T*H*W array of indices: frames are decoded a block at a time from a read-only
memory map (np.unpackbits on one block is ~2.5 GB/s here; on a whole file it is ~10x slower, spent
faulting in the output), so iterating over a file of any length needs only one block of memory.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from spikepingpong.atomic import atomic_write_bytes

LAYOUTS = ("standard", "raw1000")
RAW_SIDE = 1000
RAW_HALF_ROW_PIXELS = 500
RAW_HALF_ROW_BYTES = 64  # 500 pixel bits + 12 header bits
BLOCK_BYTES = 1 << 16  # ~64 KiB of packed input per decoded block


class SpikeFormatError(ValueError):
    """A .dat file that cannot be read as asked (its size, the geometry, the layout)."""


def frame_bytes(height: int, width: int, layout: str = "standard") -> int:
    """Bytes per frame for a geometry and layout."""
    if layout == "raw1000":
        if (height, width) != (RAW_SIDE, RAW_SIDE):
            raise SpikeFormatError(f"layout raw1000 is 1000x1000, got {height}x{width}")
        return RAW_SIDE * 2 * RAW_HALF_ROW_BYTES
    if layout != "standard":
        raise SpikeFormatError(f"layout: expected one of {LAYOUTS}, got {layout!r}")
    if height <= 0 or width <= 0 or (height * width) % 8:
        raise SpikeFormatError(f"H*W must be a positive multiple of 8, got {height}x{width}")
    return height * width // 8


class DatFile:
    """A spike .dat file opened for reading: ``len``, ``shape``, slicing, and ``blocks()``.

    layout "auto" picks raw1000 for a 1000x1000 file whose size divides into 128,000-byte frames and
    not into 125,000-byte ones. A size that leaves a partial last frame warns (strict=True raises),
    and that partial frame is never returned.
    """

    def __init__(self, path: Path | str, height: int, width: int, layout: str = "auto", strict: bool = False):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such spike file")
        size = self.path.stat().st_size
        if layout == "auto":
            layout = "standard"
            if (height, width) == (RAW_SIDE, RAW_SIDE):
                raw, std = frame_bytes(height, width, "raw1000"), frame_bytes(height, width)
                if size % raw == 0 and size % std != 0:
                    layout = "raw1000"
        self.layout = layout
        self.height, self.width = int(height), int(width)
        self.frame_bytes = frame_bytes(self.height, self.width, layout)
        n, rest = divmod(size, self.frame_bytes)
        if n == 0:
            raise SpikeFormatError(f"{self.path}: {size} bytes is less than one {height}x{width} frame "
                                   f"({self.frame_bytes} bytes): wrong geometry or an empty file")
        if rest:
            msg = (f"{self.path}: {size} bytes is not a whole number of {height}x{width} frames "
                   f"({self.frame_bytes} bytes each): {rest} trailing bytes (a truncated last frame, or the "
                   f"wrong geometry) are ignored")
            if strict:
                raise SpikeFormatError(msg)
            warnings.warn(msg, stacklevel=2)
        self.n_frames = int(n)
        self._map = np.memmap(self.path, dtype=np.uint8, mode="r", shape=(self.n_frames * self.frame_bytes,))

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.n_frames, self.height, self.width)

    def __len__(self) -> int:
        return self.n_frames

    def _decode(self, packed: np.ndarray, n: int) -> np.ndarray:
        """n frames of packed bytes -> (n, H, W) bool, upright (a flipped view)."""
        if self.layout == "raw1000":
            halves = np.unpackbits(packed.reshape(n, RAW_SIDE, 2, RAW_HALF_ROW_BYTES), axis=-1, bitorder="little")
            bits = halves[..., :RAW_HALF_ROW_PIXELS].reshape(n, RAW_SIDE, RAW_SIDE)
        else:
            bits = np.unpackbits(packed, bitorder="little").reshape(n, self.height, self.width)
        return bits.view(bool)[:, ::-1, :]

    def block_frames(self) -> int:
        return max(1, BLOCK_BYTES // self.frame_bytes)

    def blocks(self, start: int = 0, stop: int | None = None, block: int | None = None
               ) -> Iterator[tuple[int, np.ndarray]]:
        """(first frame index, (n, H, W) bool upright) for consecutive blocks of frames [start, stop)."""
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        block = block or self.block_frames()
        for t0 in range(max(0, start), stop, block):
            t1 = min(t0 + block, stop)
            packed = np.asarray(self._map[t0 * self.frame_bytes:t1 * self.frame_bytes])
            yield t0, self._decode(packed, t1 - t0)

    def read(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Frames [start, stop) as one (n, H, W) bool array, decoded block by block into it."""
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        start = max(0, start)
        out = np.empty((max(0, stop - start), self.height, self.width), bool)
        for t0, bits in self.blocks(start, stop):
            out[t0 - start:t0 - start + bits.shape[0]] = bits
        return out

    def __getitem__(self, index: int | slice) -> np.ndarray:
        if isinstance(index, slice):
            start, stop, step = index.indices(self.n_frames)
            frames = self.read(start, stop)
            return frames[::step] if step != 1 else frames
        i = int(index) + (self.n_frames if index < 0 else 0)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {index} out of range for {self.n_frames} frames")
        return self.read(i, i + 1)[0]

    def window_mean(self, centre: int, half: int) -> np.ndarray:
        """Mean spike rate (H, W) float over frames [centre - half, centre + half]."""
        lo, hi = max(0, centre - half), min(self.n_frames, centre + half + 1)
        acc = np.zeros((self.height, self.width))
        for _, bits in self.blocks(lo, hi):
            acc += bits.sum(0)
        return acc / max(1, hi - lo)


def geometry_warning(mean_image: np.ndarray) -> str | None:
    """A warning when the image looks sheared (rows don't continue each other): the wrong width.

    Natural scenes correlate along both axes; a wrong width shifts each row against the next, so the
    row-to-row correlation collapses while the pixel-to-pixel one stays.
    """
    m = np.asarray(mean_image, float)
    if m.shape[0] < 4 or m.shape[1] < 4 or m.std() == 0:
        return None

    def corr(a: np.ndarray, b: np.ndarray) -> float:
        a, b = a.ravel() - a.mean(), b.ravel() - b.mean()
        d = np.sqrt((a @ a) * (b @ b))
        return float(a @ b / d) if d > 0 else 0.0

    horizontal = corr(m[:, :-1], m[:, 1:])
    vertical = corr(m[:-1], m[1:])
    if horizontal > 0.5 and vertical < 0.5 * horizontal:
        return (f"rows correlate {vertical:.2f} with their neighbours against {horizontal:.2f} along them: "
                "the image looks sheared; check the height and width")
    return None


def read_dat(path: Path | str, height: int, width: int, layout: str = "auto", strict: bool = False) -> np.ndarray:
    """Every frame of a .dat file as a (T, H, W) bool array, upright. For long files use DatFile."""
    return DatFile(path, height, width, layout, strict).read()


def encode(spikes: np.ndarray, layout: str = "standard") -> bytes:
    """Pack (T, H, W) spikes (bool or 0/1) into .dat bytes (rows flipped, LSB first)."""
    s = np.asarray(spikes)
    if s.ndim == 2:
        s = s[None]
    if s.ndim != 3:
        raise SpikeFormatError(f"spikes: expected (T, H, W), got shape {s.shape}")
    t, h, w = s.shape
    frame_bytes(h, w, layout)
    if s.dtype != bool and not np.isin(s, (0, 1)).all():
        raise SpikeFormatError("spikes: expected booleans or 0/1 values")
    flipped = s[:, ::-1, :].astype(np.uint8)
    if layout == "raw1000":
        halves = np.zeros((t, RAW_SIDE, 2, RAW_HALF_ROW_BYTES * 8), np.uint8)
        halves[..., :RAW_HALF_ROW_PIXELS] = flipped.reshape(t, RAW_SIDE, 2, RAW_HALF_ROW_PIXELS)
        return np.packbits(halves, axis=-1, bitorder="little").tobytes()
    return np.packbits(flipped.reshape(t, -1), axis=-1, bitorder="little").tobytes()


def write_dat(path: Path | str, spikes: np.ndarray, layout: str = "standard") -> None:
    """Write spikes (T, H, W) as a .dat file, atomically (a temporary name, then a rename)."""
    atomic_write_bytes(path, encode(spikes, layout))
