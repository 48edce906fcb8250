"""Rendering in a process of its own, for the real-time backend (`sim-egm`).

On `sim-egm` the world, the controller, the EGM client and the fake controller's thread share one
interpreter and run on the wall clock; a rendered frame costs ~5 ms of it, so ticks started late.
A frame is not needed when it is exposed, only when it arrives (30 ms later), so `AsyncCamera` takes
the exposure's inputs (the ball at the sub-exposure instants, the arm's objects, the drop draw) in the
loop and a renderer process draws the frame into shared memory meanwhile; the frame is collected when
it is due (`PendingFrame.result`, which waits only if the renderer is behind).

The renderer is a fresh interpreter (`subprocess`, POSIX pipes), started and waited for when the camera
is made, so the first frame does not wait for its imports. It is an `RgbdCamera` of the same config: the
same scene, the same noise model. Its noise is
drawn from a generator seeded by the loop's own generator, one seed a frame, so a frame depends on its
seed and inputs alone. Images come back through a ring of shared-memory slots; a slot is reused only
after its frame was collected (the ring holds more frames than can be in flight at 60 Hz with 30 ms of
latency).
"""

from __future__ import annotations

from dataclasses import dataclass
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np

from spikepingpong.interfaces import Frame
from spikepingpong.sim.camera import CameraConfig, Capsule, Disc, RgbdCamera

SLOTS = 8
TIMEOUT_S = 5.0  # a frame not rendered in this long means the renderer is gone
STARTUP_S = 60.0  # a fresh interpreter importing numpy and this package, and the static scene


class RenderProcessError(RuntimeError):
    """The renderer process died or stopped answering."""


def _layout(cfg: CameraConfig) -> tuple[int, int]:
    colour = cfg.height * cfg.width * 3
    depth = cfg.height * cfg.width * 4
    return colour, colour + depth


def _objects_to_wire(objects) -> list[tuple]:
    out = []
    for o in objects:
        if isinstance(o, Disc):
            out.append(("disc", np.asarray(o.centre, float), np.asarray(o.normal, float), float(o.radius), o.rgb))
        elif isinstance(o, Capsule):
            out.append(("capsule", np.asarray(o.a, float), np.asarray(o.b, float), float(o.radius), o.rgb))
    return out


def _objects_from_wire(items) -> list:
    return [Disc(a, b, r, rgb) if kind == "disc" else Capsule(a, b, r, rgb) for kind, a, b, r, rgb in items]


def _serve(conn_in, conn_out, shm: shared_memory.SharedMemory, cfg: CameraConfig, pool_seed: int) -> None:
    """The renderer: jobs (slot, seed, ball positions or None, objects) in, (slot, ok) out, until None."""
    try:
        cam = RgbdCamera(cfg, rng=np.random.default_rng(pool_seed))
        colour, depth = cam.render_static()
        static = (colour.astype(np.float32), depth.astype(np.float32))
        cam._noise((cfg.height, cfg.width, 3))  # the noise pool, drawn once from the pool seed
        n_col, n_slot = _layout(cfg)
        conn_out.send(("ready", True))  # started: the loop's first frame will not wait for the imports
        while True:
            try:
                job = conn_in.recv()
            except EOFError:  # the loop's process is gone
                return
            if job is None:
                return
            slot, seed, balls, objects = job
            try:
                cam.rng = np.random.default_rng(seed)  # the frame's noise offsets: from its own seed
                rgb, dep = cam.render(balls, static=static, objects=_objects_from_wire(objects))
                base = slot * n_slot
                buf = shm.buf
                np.frombuffer(buf, np.uint8, n_col, base).reshape(cfg.height, cfg.width, 3)[:] = rgb[..., ::-1]
                np.frombuffer(buf, np.float32, cfg.height * cfg.width, base + n_col).reshape(
                    cfg.height, cfg.width)[:] = dep
                conn_out.send((slot, True))
            except Exception as exc:  # reported to the loop, which raises it there
                conn_out.send((slot, f"{type(exc).__name__}: {exc}"))
    finally:
        shm.close()


def _child_main(fd_in: int, fd_out: int) -> None:
    """The renderer process's entry: a fresh interpreter (not a fork of the loop's, whose pages it would
    share copy-on-write, nor a re-import of the caller's main module), talking over two pipes."""
    from multiprocessing import resource_tracker
    from multiprocessing.connection import Connection

    conn_in, conn_out = Connection(fd_in, writable=False), Connection(fd_out, readable=False)
    shm_name, cfg, pool_seed = conn_in.recv()
    # the loop's process owns the segment: this one's resource tracker must not remove it at exit
    shm = shared_memory.SharedMemory(name=shm_name)
    resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    _serve(conn_in, conn_out, shm, cfg, pool_seed)


@dataclass
class PendingFrame:
    """A frame being rendered: it stands in the camera's queue until it arrives."""

    camera: AsyncCamera
    slot: int
    t_exposure: float
    t_arrival: float

    def result(self) -> Frame:
        return self.camera._collect(self)


class AsyncCamera:
    """An `RgbdCamera` whose frames are drawn in a renderer process (see the module docstring). It has
    the camera's `config`, `rng` and `capture`; `capture` returns a `PendingFrame` (or None for a drop),
    and `close()` stops the renderer."""

    def __init__(self, camera: RgbdCamera, pool_seed: int = 0):
        self.config = camera.config
        self.rng = camera.rng
        self.T_world_cam = camera.T_world_cam
        n_col, n_slot = _layout(self.config)
        self._n_col, self._n_slot = n_col, n_slot
        self._shm: shared_memory.SharedMemory | None = shared_memory.SharedMemory(create=True, size=SLOTS * n_slot)
        import os
        import subprocess
        import sys
        from multiprocessing.connection import Connection

        child_reads, parent_writes = os.pipe()
        parent_reads, child_writes = os.pipe()
        package_root = str(Path(__file__).resolve().parents[2])  # where this package imports from
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([package_root, os.environ.get("PYTHONPATH", "")]))
        self._proc = subprocess.Popen(
            [sys.executable, "-c", f"from spikepingpong.sim.render_process import _child_main; "
                                   f"_child_main({child_reads}, {child_writes})"],
            pass_fds=(child_reads, child_writes), env=env, stdin=subprocess.DEVNULL)
        os.close(child_reads)
        os.close(child_writes)
        self._send = Connection(parent_writes, readable=False)
        self._conn = Connection(parent_reads, writable=False)
        self._send.send((self._shm.name, self.config, pool_seed))
        try:  # wait for it to start (an interpreter and the static scene: a second or two), not the first frame
            if not self._conn.poll(STARTUP_S) or self._conn.recv() != ("ready", True):
                raise RenderProcessError(f"the renderer process did not start in {STARTUP_S:.0f} s")
        except (EOFError, OSError) as exc:
            self.close()
            raise RenderProcessError(f"the renderer process failed to start (exit code {self._proc.poll()}): "
                                     f"{exc}") from None
        except RenderProcessError:
            self.close()
            raise
        self._free = list(range(SLOTS))
        self._busy: set[int] = set()  # slots sent to the renderer and not collected yet
        self._done: dict[int, bool | str] = {}

    def capture(self, t_exposure: float, ball_at, sub_samples: int = 5, objects=()) -> PendingFrame | None:
        cfg = self.config
        if self.rng.random() < cfg.drop_probability:
            return None
        ts = t_exposure + cfg.exposure_s * (np.arange(sub_samples) + 0.5 - sub_samples / 2) / sub_samples
        pts = [ball_at(t) for t in ts]
        balls = np.array([p for p in pts if p is not None]) if any(p is not None for p in pts) else None
        if not self._free:
            raise RenderProcessError(f"all {SLOTS} frame slots are waiting to be collected; collect frames as they "
                                     "arrive")
        slot = self._free.pop(0)
        self._busy.add(slot)
        if self._proc.poll() is not None:
            raise RenderProcessError(f"the renderer process is gone (exit code {self._proc.returncode})")
        self._send.send((slot, int(self.rng.integers(2**63)), balls, _objects_to_wire(objects)))
        return PendingFrame(self, slot, t_exposure, t_exposure + cfg.latency_s)

    def _wait(self, slot: int) -> None:
        while slot not in self._done:
            try:
                if not self._conn.poll(TIMEOUT_S):
                    raise RenderProcessError(f"the renderer process did not answer in {TIMEOUT_S} s "
                                             f"(alive: {self._proc.poll() is None})")
                done, ok = self._conn.recv()
            except (EOFError, OSError) as exc:
                raise RenderProcessError(f"the renderer process is gone (exit code {self._proc.poll()}): "
                                         f"{exc}") from None
            self._done[done] = ok

    def _collect(self, pending: PendingFrame) -> Frame:
        cfg = self.config
        self._wait(pending.slot)
        ok = self._done.pop(pending.slot)
        if ok is not True:
            raise RenderProcessError(f"the renderer failed: {ok}")
        base = pending.slot * self._n_slot
        assert self._shm is not None, "the camera was closed"
        bgr = np.frombuffer(self._shm.buf, np.uint8, self._n_col, base).reshape(cfg.height, cfg.width, 3).copy()
        depth = np.frombuffer(self._shm.buf, np.float32, cfg.height * cfg.width, base + self._n_col).reshape(
            cfg.height, cfg.width).copy()
        self._busy.discard(pending.slot)
        self._free.append(pending.slot)
        return Frame(bgr, depth, pending.t_exposure, pending.t_arrival)

    def drain(self) -> None:
        """Wait for every frame still being rendered and free its slot (an episode ended before they
        arrived)."""
        for slot in sorted(self._busy):
            self._wait(slot)
            self._done.pop(slot, None)
            self._free.append(slot)
        self._busy.clear()

    def close(self) -> None:
        """Stop the renderer and free the shared memory (a second call does nothing)."""
        if self._shm is None:
            return
        import subprocess

        try:
            self._send.send(None)
        except (OSError, ValueError):
            pass
        try:
            self._proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._send.close()
        self._conn.close()
        self._shm.close()
        self._shm.unlink()
        self._shm = None
