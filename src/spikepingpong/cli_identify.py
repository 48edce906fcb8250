"""`spikepingpong identify physics`: the flight and bounce model identified from real trajectories."""

from __future__ import annotations

import argparse
import json
import sys

from spikepingpong.cli_checks import CliError, input_file, make_parent, output_file, positive_int


def _fraction(text: str) -> float:
    try:
        f = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text!r}") from None
    if not 0 <= f < 1:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text!r}")
    return f


def _cmd_identify_physics(args: argparse.Namespace) -> int:
    from spikepingpong.atomic import atomic_write_json
    from spikepingpong.eval import TrajectoryError
    from spikepingpong.eval.identify import identify_files

    paths = [input_file(p, "trajectory file") for p in args.files]
    out = output_file(args.out, "--out", (".json",)) if args.out else None
    if out is not None:
        make_parent(out)
    quiet = args.json or args.quiet
    try:
        pset, report = identify_files(paths, holdout=args.holdout, seed=args.seed, name=args.name,
                                      iterations=args.iterations,
                                      progress=None if quiet else lambda m: print(m, file=sys.stderr, flush=True))
    except TrajectoryError as exc:
        raise CliError(str(exc)) from None
    if quiet:  # otherwise said as the files were read
        for e in report["skipped"]:
            print(f"spikepingpong: skipped {e}", file=sys.stderr)
    if out is not None:
        atomic_write_json(out, pset.as_dict())
        report["written"] = str(out)
    if args.json:
        print(json.dumps(report, allow_nan=False))
        return 0
    _print_report(report)
    if out is not None:
        print(f"wrote the parameter set {pset.name!r} to {out} (load it with --params {out})")
    return 0


def _print_report(report: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    t = Table(title=f"identified coefficients ({report['fit']['throws']} throws, whole trajectories)")
    for col in ("coefficient", "value", "1-sigma", "literature", "identified by the data"):
        t.add_column(col, justify="right")
    for k, c in report["coefficients"].items():
        t.add_row(k, f"{c['value']:.4g}", f"{c['sigma']:.2g}", f"{c['literature']:.4g}",
                  "yes" if c["identified"] else "no (prior)")
    con.print(t)
    f = report["fit"]
    print(f"fit: RMS median {f['rms_mm_median']:.2f} mm (p90 {f['rms_mm_p90']:.2f}), "
          f"reduced chi2 {f['reduced_chi2']:.2f}, {f['iterations']} iterations")
    for s in report["spin_by_launch"]:
        print(f"launcher {s['launch']}: spin {[round(v, 1) for v in s['mean_radps']]} "
              f"+- {[round(v, 1) for v in s['sigma_radps']]} rad/s")
    d = report["drop_rebound_cm"]
    print(f"30 cm drop rebounds {d['identified']:.1f} cm (literature set {d['literature']:.1f}; ITTF about 23)")
    if "held_out" in report:
        h = Table(title="held-out throws: validation-plane median error (mm), by fit window")
        for col in ("file", "n", "set", "spin prior", "0.15 s", "0.25 s", "0.35 s", "whole RMS mm"):
            h.add_column(col, justify="right")
        for which in ("identified", "literature"):
            for name, row in report["held_out"][which].items():
                for method in ("prior", "generic"):
                    if which == "literature" and method == "prior":
                        continue
                    v = row[method]
                    h.add_row(name, str(row["n"]), which, "launcher" if method == "prior" else "generic",
                              *(f"{v[w]:.1f}" if v[w] is not None else "-" for w in ("0.15", "0.25", "0.35")),
                              f"{row['whole_rms_mm']:.2f}" if "whole_rms_mm" in row else "")
        con.print(h)


def add_identify_command(sub) -> None:
    idp = sub.add_parser("identify", help="identify a model from real data")
    isub = idp.add_subparsers(dest="what", metavar="WHAT", required=True)
    ph = isub.add_parser(
        "physics", help="fit the flight and bounce model to recorded real trajectories",
        description="Fit the table restitution (and its fall with impact speed), table friction, drag, lift slope "
                    "and saturation and spin decay jointly with every throw's initial position, velocity and spin, "
                    "over whole trajectories (before and after the bounce), by Levenberg-Marquardt with weak "
                    "literature priors on the coefficients and the real-spin prior on each throw. Reports each "
                    "coefficient with its 1-sigma uncertainty, the fit, the spins per launcher setting, and the "
                    "validation-plane error on held-out throws (which are named in the output). --out writes the "
                    "set (with its provenance) as JSON, usable by `validate trajectories --params`.")
    ph.add_argument("files", nargs="+", help="HDF5 (MPI ball_prediction layout) or CSV trajectory files")
    ph.add_argument("--holdout", type=_fraction, default=0.3,
                    help="fraction of each file's throws kept out of the fit and scored (default 0.3)")
    ph.add_argument("--seed", type=int, default=0, help="seed of the held-out draw (default 0)")
    ph.add_argument("--name", default="mpi-identified", help="the set's name (default mpi-identified)")
    ph.add_argument("--iterations", type=positive_int, default=40, help="at most this many LM iterations (default 40)")
    ph.add_argument("--out", default=None, metavar="PARAMS.json", help="write the identified set here")
    ph.add_argument("--json", action="store_true", help="print one JSON object (the whole report)")
    ph.add_argument("--quiet", action="store_true", help="no progress lines")
    ph.set_defaults(func=_cmd_identify_physics)


__all__ = ["add_identify_command"]
