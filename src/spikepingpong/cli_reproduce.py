"""`spikepingpong reproduce [TABLE...]`: every table of the paper in one command, ours beside theirs."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from spikepingpong.cli_checks import CliError, cluster_options, cluster_spec


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from spikepingpong.runtime import reproduce as R
    from spikepingpong.runtime.parallel import ParallelError, open_executor
    from spikepingpong.runtime.progress import shot_progress
    from spikepingpong.runtime.reproduce_report import write_report

    if args.readme is not None and not Path(args.readme).is_file():
        raise CliError(f"--readme: {args.readme}: no such file")
    tables = list(dict.fromkeys(args.tables)) or list(R.TABLES)
    bad = [t for t in tables if t not in R.TABLES]
    if bad:
        raise CliError(f"unknown table {bad[0]!r}; expected any of: {', '.join(R.TABLES)}")
    preset = R.PRESETS[args.preset]
    out = Path(args.out or f"reproduce-{preset.name}")
    if args.report_only:
        if not (out / R.RUN_FILE).is_file():
            raise CliError(f"--report-only: {out} holds no reproduce run")
        results = write_report(out)
        _print_summary(results, out)
        _readme(args, results)
        return 0
    resume = getattr(args, "resume", False)
    try:
        todo = R.prepare(out, tables, preset, resume) if not args.dry_run else \
            R.plan([t for t in tables if t not in R.unavailable(tables)], preset)
    except R.ReproduceError as exc:
        raise CliError(str(exc)) from None
    for t, why in R.unavailable(tables).items():
        print(f"note: the {t} table cannot run: {why}", file=sys.stderr)
    est = R.estimate_s(todo)
    print(f"reproduce ({preset.name} preset): {', '.join(tables)}; {len(todo)} cells to run"
          f"{' (the others are finished)' if resume else ''}, about {est / 60:.0f} min on a 2-core machine "
          f"with two workers; writing to {out}", file=sys.stderr)
    if args.dry_run:
        for c in todo:
            print(c.key)
        return 0
    spec = cluster_spec(args)
    t0 = time.perf_counter()

    def bar(cell):
        from contextlib import nullcontext

        shots = cell.d.get("shots", 0) if cell.kind in ("eval", "contact") else 0
        if not shots:
            return nullcontext(None)
        return shot_progress(cell.kind, shots, enabled=not args.no_progress, transient=True)

    try:
        with open_executor(spec) as ex:
            results = R.run_all(out, tables, preset, executor=ex, resume=resume,
                                on_cell=lambda c, i, n: print(f"[{i + 1}/{n}] {c.key}", file=sys.stderr),
                                shot_bar=bar, progress_text=lambda s: print(f"  {s}", file=sys.stderr),
                                on_failure=lambda c, why: print(f"  could not run {c.key}: {why}", file=sys.stderr))
    except (ParallelError, R.ReproduceError) as exc:
        raise CliError(str(exc)) from None
    print(f"finished in {(time.perf_counter() - t0) / 60:.1f} min", file=sys.stderr)
    _print_summary(results, out)
    _readme(args, results)
    if results["failed_cells"]:
        print(f"{len(results['failed_cells'])} cells could not run (their tables show 'not run'); fix what is "
              "said above and add --resume to run only them", file=sys.stderr)
        return 1
    return 0


def _readme(args: argparse.Namespace, results: dict) -> None:
    from spikepingpong.runtime.reproduce_report import update_readme

    if args.readme is not None:
        update_readme(args.readme, results)
        print(f"updated the Results section of {args.readme}")


def _print_summary(results: dict, out: Path) -> None:
    from rich.console import Console

    from spikepingpong.runtime.reproduce_report import json_table_markdown

    con = Console()
    for t, info in results["tables"].items():
        con.print(f"[bold]{t}[/bold]: {info['title']}")
        print(json_table_markdown(info))
        print()
    print(f"wrote {out / 'report.md'}, {out / 'results.json'} and the plots")




def add_reproduce_command(sub) -> None:
    from spikepingpong.runtime.reproduce import PRESETS, TABLES

    p = sub.add_parser(
        "reproduce", help="every table of the paper in one command, ours beside theirs",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run the paper's experiments on the simulator and write report.md (every table in the "
                    "paper's layout, ours beside theirs), results.json (one key per table, each with 'ours' and "
                    "'paper') and plots into --out.\n\n"
                    "Tables:\n"
                    "  contact         hit-point prediction error: System 1, the RNN, System 1 + System 2, ours\n"
                    "  single-target   A-D within 30 / 20 cm: the fixed stroke, ACT and DP with and without\n"
                    "                  vision, IMPACT (the full system), IMPACT relabelled in hindsight (ours)\n"
                    "                  and the planner\n"
                    "  sequence        the 100-shot random-target sequence, overall and per region\n"
                    "  ood             the full system with the launcher 0.5 m left and right (never trained on)\n"
                    "  human           IMPACT fine-tuned on one real player's demonstrations, tested on that\n"
                    "                  player and on another it never saw\n"
                    "  precision-10cm  within 10 cm, beside Buchler et al.'s HYSR\n"
                    "  ablation        System 1 + IMPACT, RNN + IMPACT, the full system\n"
                    "  failures        the failure breakdown\n"
                    "  inference       the policy benchmark\n\n"
                    "Each cell runs on every seed of the preset (seeds no model was trained on) and is reported "
                    "as mean +- sd over them. Every finished cell is written atomically to cells/; --resume "
                    "skips the finished ones, so a killed run loses only the cell in progress.\n\n"
                    "Presets: quick (one seed, 8 shots per region: under 10 minutes on a 2-core machine), "
                    "paper (three seeds, the paper's counts: 100 shots a cell, 100 demonstrations of the player)")
    p.add_argument("tables", nargs="*", metavar="TABLE", help=f"the tables to make (default all: {', '.join(TABLES)})")
    p.add_argument("--preset", choices=[k for k in PRESETS if k != "tiny"] + ["tiny"], default="quick",
                   help="quick (default) or paper; tiny is for tests")
    p.add_argument("--out", default=None, help="the output folder (default ./reproduce-PRESET); new or empty, "
                                               "unless --resume")
    p.add_argument("--dry-run", action="store_true", help="list the cells and the estimated time; run nothing")
    p.add_argument("--report-only", action="store_true",
                   help="rebuild report.md, results.json and the plots from the finished cells in --out")
    p.add_argument("--readme", default=None, metavar="README.md",
                   help="write the tables into this README's Results section (replaced between its markers, or "
                        "appended)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    cluster_options(p, resume="--out's cells/")
    p.set_defaults(func=_cmd_reproduce)
