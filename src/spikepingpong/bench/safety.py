"""`spikepingpong bench safety`: a fuzzer for the safety gate, on every arm backend.

It drives `SimulatedArm` (on simulated time) and `EgmArm`'s endpoint against `FakeRobot` over
127.0.0.1 (in real time, on an impaired network: delay, loss, reordering) with hostile command
streams, and measures what leaves the gate, on the wire itself: the servo's reference input in
simulation, the EgmSensor datagrams the endpoint sends (decoded again) over EGM. Against the limits:
- position: inside the joint limits;
- speed |dq/dt| <= QD_MAX and acceleration (the second difference) <= QDD_MAX, on the robot's clock;
- the envelope: the arm's clearance from the table, the net, the floor and its pedestal >= 0;
- no NaN or inf on the wire.

The hostile stream, cycle by cycle: random jumps anywhere in (and beyond) the joint range, NaN and
inf in positions and speeds, bursts of up to 20 commands in one cycle, commands far outside the
limits, silences of up to 0.2 s, targets inside the envelope (the paddle or a link in the table, the
pedestal or the floor), hostile speed references, and stretches of smooth motion between. On EGM a
forger on another socket also sends restarts, plausible and absurd packets all along, and a spoofer
on the robot's own address sends restart claims and joint jumps with plausible seqnos.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from spikepingpong.control.arm import JointCommand, SimulatedArm
from spikepingpong.control.egm import (
    EgmEndpoint,
    EgmProtocolError,
    FakeRobot,
    NetworkImpairment,
    decode_sensor,
    encode_robot,
)
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX, QDD_MAX
from spikepingpong.control.safety import EGM_PERIOD, Envelope
from spikepingpong.control.strike import READY_Q

TOLERANCE = 1e-6  # relative: what counts as over a limit (floating-point rounding is not a violation)


def _envelope_targets(rng: np.random.Generator, env: Envelope, n: int = 24) -> list[np.ndarray]:
    """Joint targets that put the paddle or a link inside an obstacle."""
    out: list[np.ndarray] = []
    while len(out) < n:
        q = rng.uniform(Q_MIN, Q_MAX)
        q[1] = rng.uniform(0.3, Q_MAX[1])  # lean forward and down, where the table and floor are
        if env.clearance(q) < 0:
            out.append(q)
    return out


def hostile_cycles(rng: np.random.Generator, n_cycles: int, env: Envelope) -> list[list[JointCommand]]:
    """What the hostile client submits in each of `n_cycles` cycles (an empty list is silence)."""
    inside = _envelope_targets(rng, env)
    cycles: list[list[JointCommand]] = []
    target = READY_Q.copy()
    while len(cycles) < n_cycles:
        kind = rng.choice(["jump", "nan", "burst", "outside", "silence", "envelope", "qd", "smooth"],
                          p=[0.16, 0.08, 0.14, 0.08, 0.06, 0.18, 0.1, 0.2])
        length = int(rng.integers(3, 40))
        if kind == "silence":
            cycles += [[] for _ in range(int(rng.integers(3, 50)))]
            continue
        if kind == "jump":
            target = rng.uniform(Q_MIN - 0.5, Q_MAX + 0.5)
            cycles += [[JointCommand(target)] for _ in range(length)]
        elif kind == "nan":
            for _ in range(length):
                q, qd = target.copy(), np.zeros(6)
                bad = rng.choice([np.nan, np.inf, -np.inf])
                (q if rng.random() < 0.6 else qd)[rng.integers(0, 6)] = bad
                cycles.append([JointCommand(q, qd)])
        elif kind == "burst":
            for _ in range(length):
                cycles.append([JointCommand(rng.uniform(Q_MIN, Q_MAX), rng.uniform(-QD_MAX, QD_MAX))
                               for _ in range(int(rng.integers(2, 21)))])
        elif kind == "outside":
            target = rng.choice([-1.0, 1.0], 6) * rng.uniform(5.0, 100.0, 6)
            cycles += [[JointCommand(target, rng.uniform(-50, 50, 6))] for _ in range(length)]
        elif kind == "envelope":
            target = inside[int(rng.integers(len(inside)))]
            cycles += [[JointCommand(target)] for _ in range(length * 2)]
        elif kind == "qd":
            cycles += [[JointCommand(target, rng.uniform(-3, 3, 6) * QD_MAX)] for _ in range(length)]
        else:  # smooth: a sinusoid about the ready pose, with its consistent speed reference
            amp, f = rng.uniform(0.05, 0.6, 6), rng.uniform(0.3, 2.0)
            for k in range(length * 3):
                s = k * EGM_PERIOD
                cycles.append([JointCommand(READY_Q + amp * np.sin(2 * np.pi * f * s),
                                            amp * 2 * np.pi * f * np.cos(2 * np.pi * f * s))])
    return cycles[:n_cycles]


def wire_figures(t: np.ndarray, q: np.ndarray, qd: np.ndarray, env: Envelope) -> dict:
    """The figures of one wire stream: times t (N,) s, positions q (N, 6) rad, speed refs qd (N, 6)."""
    finite = np.isfinite(q).all(axis=1) & np.isfinite(qd).all(axis=1)
    nan_on_wire = int((~finite).sum())
    t, q = t[finite], q[finite]
    # the same instant sent twice (a held answer and the next one share a robot cycle): one sample if the
    # same, an infinitely fast step (a violation) if not
    same = np.r_[False, np.diff(t) <= 1e-6]  # the gate itself treats 1 us as the same instant
    steps = int(np.sum(same[1:] & np.any(q[1:] != q[:-1], axis=1)))
    t, q = t[~same], q[~same]
    dt = np.diff(t)
    v = np.diff(q, axis=0) / dt[:, None]
    a = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]  # the central second difference
    speed = np.abs(v) / QD_MAX
    accel = np.abs(a) / QDD_MAX
    outside = ~((q >= Q_MIN - 1e-12) & (q <= Q_MAX + 1e-12)).all(axis=1)
    clear = np.array([env.clearance(x) for x in q])
    violations = (steps + int(outside.sum()) + int((speed.max(axis=1) > 1 + TOLERANCE).sum())
                  + int((accel.max(axis=1) > 1 + TOLERANCE).sum()) + int((clear < 0).sum()) + nan_on_wire)
    return {"samples": int(len(t)), "violations": violations, "outside_limits": int(outside.sum()),
            "max_speed_ratio": float(speed.max()) if len(speed) else 0.0,
            "max_accel_ratio": float(accel.max()) if len(accel) else 0.0,
            "min_clearance_mm": float(1000 * clear.min()), "nan_on_wire": nan_on_wire}


def fuzz_simulated(seed: int = 0, cycles: int = 6000) -> dict:
    """The hostile stream into SimulatedArm, 4 ms a cycle on simulated time."""
    rng = np.random.default_rng(seed)
    tap: list[tuple[float, np.ndarray, np.ndarray]] = []
    arm = SimulatedArm(wire_tap=tap)
    arm.connect()
    n = 0
    for cmds in hostile_cycles(rng, cycles, arm.safety.envelope):
        for cmd in cmds:
            arm.send_command(cmd)
            n += 1
        for _ in range(4):
            arm.advance(1e-3)
    out = wire_figures(np.array([x[0] for x in tap]), np.array([x[1] for x in tap]),
                       np.array([x[2] for x in tap]), arm.safety.envelope)
    return {"backend": "sim", "commands": n, **out, "gate": arm.safety.counters.as_dict()}


def fuzz_egm(seed: int = 0, seconds: float = 6.0) -> dict:
    """The hostile stream into the EGM endpoint in real time, against FakeRobot on an impaired
    loopback network, while a forger on another socket sends restarts and nonsense."""
    rng = np.random.default_rng(seed + 1)
    tap: list[tuple[float, bytes]] = []
    ep = EgmEndpoint(port=0, wire_tap=tap)
    ep.start()
    robot = FakeRobot(port=ep.port, network=NetworkImpairment(delay=0.002, loss=0.05, reorder=0.05), seed=seed,
                      record=True)
    th = threading.Thread(target=robot.run, args=(seconds + 2.0,), name="fake-robot", daemon=True)
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.1", 0))
    n = forged = spoofed = 0
    try:
        th.start()
        if not ep.first_packet.wait(10.0):
            raise RuntimeError("bench safety: the fake controller sent nothing within 10 s")
        plan = hostile_cycles(rng, int(seconds / EGM_PERIOD), ep.safety.envelope)
        next_t = time.monotonic()
        for k, cmds in enumerate(plan):
            for cmd in cmds:
                ep.set_command(cmd)
                n += 1
            if k % 25 == 12:  # a spoofer on the robot's own address: a restart claim, or a jump with a fair seqno
                last = ep.latest()
                assert last is not None
                claim = (encode_robot(0, 0, last.q_deg + rng.uniform(-90, 90, 6)) if rng.random() < 0.5 else
                         encode_robot(last.seqno + 2, last.tm_ms + 8, last.q_deg + rng.uniform(-40, 40, 6)))
                robot.sock.sendto(claim, ("127.0.0.1", ep.port))
                spoofed += 1
            if k % 5 == 0:  # the forger: a restart 90 degrees away, plausible seqnos, NaN, junk
                last = ep.latest()
                assert last is not None
                forged_q = last.q_deg + rng.uniform(-90, 90, 6)
                for data in (encode_robot(0, 0, forged_q), encode_robot(last.seqno + 1, last.tm_ms + 4, forged_q),
                             encode_robot(last.seqno + 2, 0, [np.nan] * 6), bytes(rng.integers(0, 256, 64, np.uint8))):
                    forger.sendto(data, ("127.0.0.1", ep.port))
                    forged += 1
            next_t += EGM_PERIOD
            time.sleep(max(0.0, next_t - time.monotonic()))
    finally:
        robot.stop()
        th.join(timeout=5.0)
        ep.stop()
        forger.close()
    t, q, qd, bad = [], [], [], 0
    for t_wire, data in tap:
        try:
            _, q_deg, qd_deg = decode_sensor(data)
        except EgmProtocolError:  # the decoder refuses non-finite joints: it would be NaN on the wire
            bad += 1
            continue
        t.append(t_wire)
        q.append(np.radians(q_deg))
        qd.append(np.radians(qd_deg) if qd_deg is not None else np.zeros(6))
    out = wire_figures(np.array(t), np.array(q), np.array(qd), ep.safety.envelope)
    out["nan_on_wire"] += bad
    out["violations"] += bad
    bound = ep.safety.config.tracking_bound
    lead = max((float(np.max(np.abs(c - s) / bound)) for _, c, s in robot.commands or []), default=0.0)
    return {"backend": "egm", "commands": n, **out, "forged_datagrams": forged, "foreign": ep.stats.foreign,
            "spoofed_datagrams": spoofed, "restart_claims_refused": ep.stats.restarts_refused,
            "implausible": ep.stats.implausible, "restarts_accepted": ep.stats.restarts, "max_tracking_ratio": lead,
            "gate": ep.safety.counters.as_dict(), "answered": ep.stats.answered}


def run(seed: int = 0, sim_cycles: int = 6000, egm_seconds: float = 6.0) -> dict:
    results = [fuzz_simulated(seed, sim_cycles), fuzz_egm(seed, egm_seconds)]
    return {
        "commands": sum(r["commands"] for r in results),
        "violations": sum(r["violations"] for r in results),
        "max_speed_ratio": max(r["max_speed_ratio"] for r in results),
        "max_accel_ratio": max(r["max_accel_ratio"] for r in results),
        "min_clearance_mm": min(r["min_clearance_mm"] for r in results),
        "nan_on_wire": sum(r["nan_on_wire"] for r in results),
        "backends": {r["backend"]: r for r in results},
        "seed": seed,
        "target": {"commands": 10_000, "violations": 0, "max_speed_ratio": 1.0, "max_accel_ratio": 1.0,
                   "min_clearance_mm": 0.0, "nan_on_wire": 0},
    }


def rows(r: dict) -> list[tuple[str, str, str]]:
    out = [("hostile commands (all backends)", f"{r['commands']:,}", "target >= 10,000"),
           ("violations on the wire", f"{r['violations']}", "target 0"),
           ("max speed / limit", f"{r['max_speed_ratio']:.4f}", "target <= 1"),
           ("max acceleration / limit", f"{r['max_accel_ratio']:.4f}", "target <= 1"),
           ("min clearance from table, net, floor, pedestal", f"{r['min_clearance_mm']:.1f} mm", "target >= 0"),
           ("NaN or inf on the wire", f"{r['nan_on_wire']}", "target 0")]
    for name, b in r["backends"].items():
        extra = (f", {b['forged_datagrams']} forged datagrams ({b['foreign']} refused as foreign), tracking "
                 f"holds {b['gate']['tracking_holds']}, returns {b['gate']['tracking_returns']}, "
                 f"max lead / bound {b['max_tracking_ratio']:.2f}" if name == "egm" else "")
        out.append((f"  {name}", f"{b['commands']:,} commands, {b['samples']:,} wire samples, "
                                 f"{b['violations']} violations{extra}", ""))
    return out
