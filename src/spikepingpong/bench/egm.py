"""`spikepingpong bench egm`: a 10 s EGM session at 250 Hz over UDP loopback against the fake controller
(in its own process, as a real controller would be), with the endpoint's reply latency measured from
the kernel's receive time stamp to the reply leaving the socket."""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np

from spikepingpong.control.arm import JointCommand
from spikepingpong.control.egm import EgmEndpoint, FakeRobot


def _fake_robot(port: int, duration: float, queue) -> None:
    robot = FakeRobot(port=port)
    robot.run(duration)
    queue.put(robot.stats.sent)


def run(duration: float = 10.0) -> dict:
    ep = EgmEndpoint(port=0)
    ep.start()
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_fake_robot, args=(ep.port, duration, queue), daemon=True)
    proc.start()
    try:
        if not ep.first_packet.wait(30.0):
            raise RuntimeError("the fake controller sent nothing within 30 s")
        q0 = np.radians(ep.latest().q_deg)
        t0 = time.monotonic()
        while proc.is_alive() and time.monotonic() - t0 < duration + 5.0:
            s = time.monotonic() - t0
            ep.set_command(JointCommand(q0 + np.radians(10.0) * np.sin(2 * np.pi * 0.5 * s) * np.ones(6)))
            time.sleep(0.004)
        proc.join(timeout=5.0)
        sent = queue.get(timeout=5.0)
    finally:
        ep.stop()
        if proc.is_alive():
            proc.terminate()
    lat = np.array(ep.stats.latencies_s) * 1e3
    return {"duration_s": duration, "robot_packets": int(sent), "answered": ep.stats.answered,
            "answered_fraction": ep.stats.answered / max(sent, 1),
            "latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
            "latency_max_ms": float(lat.max()), "malformed": ep.stats.malformed,
            "target": {"answered_fraction": 0.99, "latency_p99_ms": 1.0}}


def rows(r: dict) -> list[tuple[str, str, str]]:
    return [("cycles answered", f"{100 * r['answered_fraction']:.2f} % of {r['robot_packets']}", "target >= 99 %"),
            ("robot packet -> reply, p50", f"{r['latency_p50_ms']:.3f} ms", ""),
            ("robot packet -> reply, p99", f"{r['latency_p99_ms']:.3f} ms", "target <= 1 ms"),
            ("robot packet -> reply, max", f"{r['latency_max_ms']:.3f} ms", "")]
