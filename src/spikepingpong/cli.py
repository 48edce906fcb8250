"""The `spikepingpong` command: a thin layer over the library (STYLE 12). Every subcommand's work is
callable from Python; this module only parses, dispatches and prints."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from spikepingpong import __version__


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status 2, no traceback."""


def _cmd_demo(args: argparse.Namespace) -> int:
    from spikepingpong.runtime.demo import print_demo, run_demo

    result = run_demo(shots=args.shots, seed=args.seed, out=args.out, scenario=args.scenario,
                      progress=not args.no_progress)
    print_demo(result)
    return 0


def _cmd_validate_trajectories(args: argparse.Namespace) -> int:
    from spikepingpong.eval import TrajectoryError, load_throws, validate
    from spikepingpong.eval.trajectories import MPI_TABLE_Z

    try:
        throws, errors = load_throws(args.path, frame=args.frame,
                                     table_z=MPI_TABLE_Z if args.table_z is None else args.table_z)
    except TrajectoryError as exc:
        raise CliError(str(exc)) from None
    for e in errors:
        print(f"spikepingpong: skipped {e}", file=sys.stderr)
    if not throws:
        raise CliError(f"{args.path}: no usable throws")
    result = validate(throws, fit_spin=args.fit_spin)
    result["skipped"] = errors
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{Path(args.path).name}: error where the ball crosses the plane 0.2 m before its last sample")
    for col in ("model", "median mm", "p90 mm", "max mm", "throws", "fit RMS mm"):
        t.add_column(col, justify="right")
    for key, label in (("ours", "ours (drag, Magnus, friction)"), ("paper_system1", "paper System 1 (drag-free)")):
        s = result[key]
        t.add_row(label, f"{s['median_mm']:.1f}", f"{s['p90_mm']:.1f}", f"{s['max_mm']:.1f}", str(s["n"]),
                  f"{s.get('fit_rms_mm', float('nan')):.2f}")
    Console().print(t)
    ratio = result["paper_system1"]["median_mm"] / result["ours"]["median_mm"]
    print(f"our median error is {ratio:.1f}x smaller than the drag-free model's")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from spikepingpong.bench import BENCHMARKS, get_benchmark

    names = sorted(BENCHMARKS) if args.name == "all" else [args.name]
    results = {}
    for name in names:
        try:
            run, rows = get_benchmark(name)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        results[name] = res = run()
        if not args.json:
            from rich.console import Console
            from rich.table import Table

            t = Table(title=f"bench {name}: {BENCHMARKS[name]}")
            for col in ("figure", "ours", "reference / target"):
                t.add_column(col)
            for r in rows(res):
                t.add_row(*r)
            Console().print(t)
    if args.json:
        print(json.dumps(results if len(results) > 1 else results[names[0]], allow_nan=False))
    return 0


def _cmd_egm_fake_robot(args: argparse.Namespace) -> int:
    from spikepingpong.control.egm import FakeRobot, NetworkImpairment

    net = NetworkImpairment(delay=args.delay_ms / 1000.0, loss=args.loss, reorder=args.reorder)
    robot = FakeRobot(port=args.port, host=args.host, network=net, seed=args.seed)
    print(f"fake IRB 120 controller: EgmRobot every 4 ms to {args.host}:{args.port} for {args.duration:.1f} s "
          f"(delay {args.delay_ms:.1f} ms, loss {args.loss:.0%}, reorder {args.reorder:.0%})", flush=True)
    robot.run(args.duration)
    st = robot.stats
    print(f"sent {st.sent} packets, got {st.replies} replies ({st.bad_replies} unusable); "
          f"final joints {np.round(np.degrees(robot.servo.q), 3).tolist()} deg")
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from spikepingpong.sim.scenarios import make_scenario, scenario_names

    for name in scenario_names():
        print(f"{name:22s} {make_scenario(name).description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="spikepingpong",
        description="SpikePingpong: robot table tennis after the SpikePingpong paper (ICLR 2026), "
                    "with a faithful simulator as the default backend.")
    p.add_argument("--version", action="version", version=f"spikepingpong {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    d = sub.add_parser("demo", help="the main job: a simulated session of launcher shots",
                       description="Fire launcher balls in the simulated world (each shot with its own "
                                   "randomised physics), print a table and write plots and summary.json "
                                   "to a timestamped run folder.")
    d.add_argument("--shots", type=int, default=50, help="number of shots (default 50)")
    d.add_argument("--seed", type=int, default=0, help="random seed: the same seed gives the same session")
    d.add_argument("--out", default="runs", help="folder for run folders (default ./runs)")
    d.add_argument("--scenario", default="launcher-center-v0", help="shot source; see 'spikepingpong scenarios'")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_demo)

    v = sub.add_parser("validate", help="check the physics against recorded real flights")
    vsub = v.add_subparsers(dest="what", metavar="WHAT", required=True)
    vt = vsub.add_parser(
        "trajectories", help="fit each recorded throw's start and compare where it crosses a late plane",
        description="For each throw: fit the initial state to the first 0.15 s by least squares through the "
                    "physics, fly it on through the bounce, and report the error where the measured ball "
                    "crosses the plane 0.2 m before its last sample: ours beside the paper's drag-free model.")
    vt.add_argument("path", help="HDF5 (MPI ball_prediction layout, originals/<n>/) or CSV with t,x,y,z")
    vt.add_argument("--json", action="store_true", help="print one JSON object (keys ours, paper_system1)")
    vt.add_argument("--frame", choices=("world", "mpi"), default=None,
                    help="the file's frame (default: mpi for HDF5, world for CSV)")
    vt.add_argument("--table-z", type=float, default=None,
                    help="table surface height in the file's frame for --frame mpi (default 0.739 m)")
    vt.add_argument("--fit-spin", action="store_true", help="fit the spin too (for throws with spin)")
    vt.set_defaults(func=_cmd_validate_trajectories)

    b = sub.add_parser("bench", help="run a benchmark and print ours beside the reference or target",
                       description="Benchmarks: physics (flights per second), kinematics (IK and strike "
                                   "planning times), egm (a 10 s loopback session). 'all' runs every one.")
    b.add_argument("name", help="benchmark name, or 'all'")
    b.add_argument("--json", action="store_true", help="print the figures as JSON")
    b.set_defaults(func=_cmd_bench)

    e = sub.add_parser("egm", help="ABB Externally Guided Motion tools")
    esub = e.add_subparsers(dest="what", metavar="WHAT", required=True)
    fr = esub.add_parser(
        "fake-robot", help="play the robot controller's side of EGM on loopback",
        description="A fake IRB 120 controller: sends an EgmRobot every 4 ms to the PC's EGM port, runs the "
                    "servo model on the EgmSensor replies, and can delay, drop and reorder packets. It stops "
                    "by itself after --duration seconds.")
    fr.add_argument("--port", type=int, default=6510, help="the PC's EGM port to send to (default 6510)")
    fr.add_argument("--host", default="127.0.0.1", help="the PC's address (default 127.0.0.1)")
    fr.add_argument("--duration", type=float, default=10.0, help="seconds to run (default 10)")
    fr.add_argument("--delay-ms", type=float, default=0.0, help="one-way network delay in ms (default 0)")
    fr.add_argument("--loss", type=float, default=0.0, help="probability of dropping a packet (default 0)")
    fr.add_argument("--reorder", type=float, default=0.0, help="probability of swapping two packets (default 0)")
    fr.add_argument("--seed", type=int, default=0, help="seed of the loss and reorder draws")
    fr.set_defaults(func=_cmd_egm_fake_robot)

    s = sub.add_parser("scenarios", help="list the registered scenarios")
    s.set_defaults(func=_cmd_scenarios)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args))
    except CliError as exc:
        print(f"spikepingpong: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # bad options reach the library's validation
        print(f"spikepingpong: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("spikepingpong: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
