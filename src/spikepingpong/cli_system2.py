"""`spikepingpong train system2 | rnn | impact` and `spikepingpong eval [contact]`: the learned models and the
evaluations."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from spikepingpong.cli_checks import (
    CliError,
    check_policy,
    cluster_options,
    cluster_spec,
    input_dir,
    input_file,
    make_parent,
    output_dir,
    output_file,
    positive_int,
)


def _checkpoint_out(args: argparse.Namespace, shipped: list, kind: str, name: str):
    """--out checked (an .npz, never a shipped model unless --replace-shipped), or a new run folder's file."""
    from spikepingpong.runtime.runs import make_run_dir

    if args.out is None:
        return make_run_dir(output_dir("runs"), kind) / name
    out = output_file(args.out, suffixes=(".npz",))
    if any(out.resolve() == p.resolve() for p in shipped) and not args.replace_shipped:
        raise CliError(f"--out {out}: that is a model shipped with the package; write elsewhere and pass it "
                       "as a path (or add --replace-shipped to retrain the shipped one)")
    make_parent(out)
    return out


def _fit_or_fail(fit, *a, **kw) -> dict:
    """Run a training function; its ValueError (the dataset, the split, a diverged run) as a CLI error."""
    try:
        return fit(*a, **kw)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _json_result(args: argparse.Namespace, out, result: dict) -> bool:
    """--json: print the card and the curves as one JSON object (True when printed)."""
    if args.json:
        print(json.dumps({"out": str(out), "card": result["card"], "history": result["history"]}, allow_nan=False))
    return bool(args.json)


def _cmd_train_system2(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from spikepingpong.perception.system2 import SHIPPED
    from spikepingpong.training.system2 import fit_and_save, plot_history

    dataset = input_dir(args.dataset, "dataset folder")
    out = _checkpoint_out(args, list(SHIPPED.values()), "train-system2", "system2.npz")
    curve: list[str] = []
    with Progress(TextColumn("training System 2"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  TextColumn("{task.fields[last]}"), disable=args.json or args.no_progress, transient=True) as bar:
        task = bar.add_task("epochs", total=args.epochs, last="")

        def progress(epoch: int, tl: float, vl: float, mae: float) -> None:
            bar.update(task, advance=1, last=f"val MAE {mae:.1f} mm")
            if epoch % max(1, args.epochs // 10) == 0 or epoch == args.epochs - 1:
                curve.append(f"  epoch {epoch + 1:4d}: train {tl:.4f}, validation {vl:.4f} (MAE {mae:.1f} mm)")

        try:
            result = fit_and_save(dataset, out, epochs=args.epochs, seed=args.seed, progress=progress,
                                  max_train=args.max_train, plans=args.plans, timing=not args.no_timing)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    plot = out.with_suffix(".png")
    plot_history(result["history"], plot)
    card = result["card"]
    if args.json:
        print(json.dumps({"out": str(out), "plot": str(plot), "card": card,
                          "history": {k: v for k, v in result["history"].items()}}, allow_nan=False))
        return 0
    print("validation curve:\n" + "\n".join(curve), file=sys.stderr)
    c, n = card["split"]["contacts"], card["split"]["counts"]
    print(f"{sum(c.values())} labelled contacts (train {c['train']}, validation {c['val']}, test {c['test']}; "
          f"{n['train']} training contexts with --plans {card['plans']}), predictor {card['predictor']}; "
          f"kept epoch {card['best_epoch'] + 1}")
    for part, name in (("val", "validation"), ("test", "test (held out)")):
        f = card["figures"].get(part)
        if f:
            a, b = f["system2"], f["uncorrected"]
            print(f"{name}: offset MAE {a['mae_mm']:.1f} mm (lateral {a['mae_lateral_mm']:.1f}, vertical "
                  f"{a['mae_vertical_mm']:.1f}), RMSE {a['rmse_mm']:.1f}; without System 2 {b['mae_mm']:.1f} mm; "
                  f"n = {a['n']}")
            if "label_error_vs_truth" in f:
                err = f["label_error_vs_truth"]["mae_mm"]
                print(f"  the spike labels' own error against the truth: MAE {err:.2f} mm")
            if "hit_time" in f:
                a, b = f["hit_time"]["system2"], f["hit_time"]["uncorrected"]
                print(f"  hit time: MAE {a['mae_ms']:.1f} ms (median {a['median_ms']:.1f}), without System 2 "
                      f"{b['mae_ms']:.1f} ms (median {b['median_ms']:.1f})")
                if "label_error_vs_truth" in f["hit_time"]:
                    err = f["hit_time"]["label_error_vs_truth"]["mae_ms"]
                    print(f"  the hit-time labels' own error against the truth: MAE {err:.2f} ms")
    print(f"wrote {out} (model card inside) and {plot}")
    return 0


def _training_options(t, name: str, epochs: int, json_help: str, progress: bool = True) -> None:
    """The options every `train` command shares: the dataset, --out, --epochs, --seed, --json (and
    --no-progress); --replace-shipped is hidden (retraining a shipped model is deliberate)."""
    t.add_argument("dataset", help="a dataset folder written by 'spikepingpong collect'")
    t.add_argument("--out", default=None, help=f"checkpoint (.npz; default: {name} in a new run folder)")
    t.add_argument("--epochs", type=positive_int, default=epochs, help=f"training epochs (default {epochs})")
    t.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    t.add_argument("--replace-shipped", action="store_true", help=argparse.SUPPRESS)
    t.add_argument("--json", action="store_true", help=json_help)
    if progress:
        t.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_train_system2(trsub) -> None:
    t = trsub.add_parser(
        "system2", help="System 2, the spike-trained hit-point calibrator, on a recorded dataset",
        description="Read every labelled contact of a dataset recorded by 'collect' (the spike camera on): what the "
                    "controller saw at its last plan (the last 10 filtered states and the hit point) and the "
                    "contact offset the spike camera measured, and (unless --no-timing) how much later than "
                    "predicted the RGB-D track shows the ball crossing the hitting plane. Split by episode "
                    "(70/15/15, a fixed hash, written to "
                    "the dataset's meta/system2_split.json), train the MLP + Transformer (Adam 1e-3, cosine, batch "
                    "32), keep the epoch with the lowest validation loss, and report the held-out test part. "
                    "Writes the checkpoint (.npz: weights, normalisers, config, model card) atomically and a plot "
                    "of the curves beside it.")
    _training_options(t, "system2.npz", 200, "one JSON object: the model card and the curves")
    t.add_argument("--max-train", type=positive_int, default=None,
                   help="use only the first N training contacts, each with all its contexts (for the curve of error "
                        "against dataset size; validation and test stay whole)")
    t.add_argument("--plans", choices=("last", "all"), default="last",
                   help="the contexts trained on: 'last', each contact's last plan (the paper's pairing; default), "
                        "or 'all' its plans, each labelled from its own predicted point (System 2 is asked at each)")
    t.add_argument("--no-timing", action="store_true",
                   help="learn the contact offset D alone, as the paper's System 2 does; by default the model also "
                        "learns the hit time's correction (ms), labelled by when the RGB-D track shows the ball "
                        "crossing the hitting plane, and the controller meets the ball at the corrected time")
    t.set_defaults(func=_cmd_train_system2)


def _cmd_eval_contact(args: argparse.Namespace) -> int:
    from spikepingpong.runtime.contact_eval import ROWS, available, run
    from spikepingpong.runtime.parallel import ParallelError, open_executor
    from spikepingpong.runtime.progress import shot_progress
    from spikepingpong.training.system2 import training_seeds

    given = [f"--{k.replace('_', '-')}" for k in ("policy", "predictor", "system2", "scenario", "out", "follow_through",
                                                  "camera")
             if getattr(args, k, None) is not None] + (["--sequence"] if getattr(args, "sequence", False) else []) \
        + (["--no-side-timing"] if getattr(args, "no_side_timing", False) else [])
    if getattr(args, "resume", False):
        given.append("--resume")
    if given:
        raise CliError(f"eval contact runs every hit predictor with the fixed stroke: {', '.join(given)} do not "
                       "apply (it takes --shots, --seed, --json, --no-progress, --workers, --scheduler)")
    args.shots = 200 if args.shots is None else args.shots
    args.seed = 7000 if args.seed is None else args.seed
    ok, _ = available(ROWS)
    overlap = training_seeds() & {args.seed}
    if overlap:
        print(f"spikepingpong: warning: seed {args.seed} is one the shipped System 2 was trained on: this is not a "
              "held-out figure", file=sys.stderr)
    try:
        with shot_progress("contact", {r.name: args.shots for r in ok}, enabled=not (args.json or args.no_progress),
                           transient=True) as tick, open_executor(cluster_spec(args)) as ex:
            result = run(args.shots, args.seed, progress=lambda name, shot: tick(shot, name), executor=ex)
    except ParallelError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"contact offset on the paddle, {args.shots} launcher shots of seed {args.seed} (mm)")
    for col in ("predictor", "MAE", "RMSE", "lateral MAE", "vertical MAE", "hit rate", "n", "paper MAE"):
        t.add_column(col, justify="right")
    fmt = lambda v, p=".1f": "-" if v is None else format(v, p)  # noqa: E731
    for r in ROWS:
        if r.name not in result:
            continue
        row = result[r.name]
        paper = result["paper"].get(r.name, {}).get("mae_mm")
        t.add_row(r.name, fmt(row["mae_mm"]), fmt(row["rmse_mm"]), fmt(row["mae_lateral_mm"]),
                  fmt(row["mae_vertical_mm"]), fmt(row["hit_rate"], ".0%"), str(row["n"]), fmt(paper))
    if "rnn" not in result:
        t.add_row("rnn (paper only)", "-", "-", "-", "-", "-", "-", fmt(result["paper"]["rnn"]["mae_mm"]))
    Console().print(t)
    for name, why in result["not_run"].items():
        print(f"{name}: not run ({why})")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from spikepingpong.runtime.evaluate import EvalConfig, evaluate, write
    from spikepingpong.runtime.parallel import PENDING, ParallelError, open_executor
    from spikepingpong.runtime.progress import shot_progress
    from spikepingpong.runtime.session import STROKE_POLICIES
    from spikepingpong.sim import make_scenario

    for name, default in (("policy", "planner"), ("predictor", "physics"), ("scenario", "launcher-center-v0"),
                          ("shots", 100), ("seed", 8000)):
        if getattr(args, name) is None:
            setattr(args, name, default)
    if args.policy not in STROKE_POLICIES:
        input_file(args.policy, "stroke policy checkpoint")
    check_policy(args.policy, args.predictor, args.system2)
    make_scenario(args.scenario)
    if args.system2 is None:
        args.system2 = "none"
    _system2_check(args)
    if args.out:
        output_dir(args.out)
    cfg = EvalConfig(policy=args.policy, predictor=args.predictor, system2=args.system2, scenario=args.scenario,
                     shots=args.shots, seed=args.seed, sequence=args.sequence,
                     follow_through_s=0.0 if args.follow_through is None else args.follow_through,
                     camera="rendered" if args.camera is None else args.camera,
                     side_timing=not args.no_side_timing)
    resume = getattr(args, "resume", False)
    if resume and not args.out:
        raise CliError("--resume: give the --out folder of the run to finish (its finished shots are kept there)")
    try:
        with shot_progress("eval", args.shots, enabled=not (args.json or args.no_progress), transient=True) as tick, \
                open_executor(cluster_spec(args)) as ex:
            s = evaluate(cfg, progress=lambda i, shot: tick(shot), executor=ex, resume=resume,
                         pending=Path(args.out) / PENDING if args.out else None)
    except ParallelError as exc:
        raise CliError(str(exc)) from None
    for w in s["warnings"]:
        print(f"spikepingpong: warning: {w}", file=sys.stderr)
    files = write(args.out, s) if args.out else []
    out = {k: v for k, v in s.items() if k not in ("_session", "per_shot")}
    if args.json:
        from spikepingpong.atomic import json_safe

        print(json.dumps(json_safe(out), allow_nan=False))
        return 0
    _print_eval(out, files, args.out)
    return 0


def _print_eval(s: dict, files: list[str], out) -> None:
    from rich.console import Console
    from rich.table import Table

    def pct(m: dict, k: str) -> str:
        v, ci = m.get(k), m.get("intervals_95", {}).get(k)
        if v is None:
            return "-"
        return f"{100 * v:.0f} %" + (f" [{100 * ci[0]:.0f}-{100 * ci[1]:.0f}]" if ci else "")

    sys2 = "" if s["system2"] == "none" else f" + System 2 ({s['system2']})"
    t = Table(title=f"{s['policy']} stroke, {s['predictor']} predictor{sys2}: {s['valid_shots']} shots of seed "
                    f"{s['seed']}, {s['scenario']}" + (" (random-target sequence)" if s["sequence"] else ""))
    for col in ("target", "shots", "hit", "returned", "<= 30 cm", "<= 20 cm", "<= 10 cm", "mean distance"):
        t.add_column(col, justify="right")
    for name, m in [("all", s)] + list(s["by_target"].items()):
        d = m.get("landing_distance_m")
        t.add_row(name, str(m["valid_shots"]), pct(m, "hit_rate"), pct(m, "return_rate"), pct(m, "success_30cm"),
                  pct(m, "success_20cm"), pct(m, "success_10cm"), "-" if d is None else f"{100 * d:.0f} cm")
    paper = s["paper"]["impact"]
    t.caption = (f"[95 % Wilson intervals]. The paper (IMPACT + System 1 + System 2, real robot): "
                 f"{100 * paper['success_30cm']:.0f} % within 30 cm, {100 * paper['success_20cm']:.0f} % within 20 cm, "
                 f"{100 * paper['success_10cm']:.0f} % within 10 cm; sequence {100 * paper['sequence_30cm']:.0f} %")
    base = s["paper"].get(str(s.get("policy")))
    if base is not None and s.get("policy") != "impact":
        t.caption += (f". Its {s['policy']}: {100 * base['success_30cm']:.0f} % within 30 cm, sequence "
                      f"{100 * base['sequence_30cm']:.0f} %")
    con = Console()
    con.print(t)
    fails = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in s["failures"].items() if v)
    con.print(f"failures: {fails or 'none'}")
    if files:
        con.print(f"wrote {out} ({', '.join(files)})")


def _system2_check(args: argparse.Namespace) -> None:
    from spikepingpong.perception.system2 import load_correction

    if args.system2 not in ("shipped", "none"):
        input_file(args.system2, "System 2 checkpoint")
    try:
        load_correction(args.system2, args.predictor)
    except ValueError as exc:
        raise CliError(f"--system2 {args.system2}: {exc}") from None


def add_eval_commands(sub) -> None:
    from spikepingpong.runtime.session import STROKE_POLICIES

    ev = sub.add_parser(
        "eval", help="measure a configuration (stroke policy, predictor, System 2) on held-out shots",
        description="Run launcher shots aimed at A, B, C, D in turn (or --sequence: the paper's random-target "
                    "task, 25 per region in a random order) through the whole simulated loop and report the "
                    "demo's table: hit and return rates, success within 30 / 20 / 10 cm with 95 % intervals, the "
                    "mean landing distance to the target, per region, and the failures. Seeds are used as given: "
                    "use seeds no training used (a seed a shipped model was trained on is warned about). "
                    "'eval contact' is the paper's hit-point prediction table.")
    ev.add_argument("--policy", default=None,
                    metavar="|".join(STROKE_POLICIES[:1] + STROKE_POLICIES[2:]) + "|PATH",
                    help="the stroke policy (default planner: the model-based stroke planner); fixed: the default "
                         "stroke; impact / impact-per-region / impact-planner / impact-hindsight / "
                         "impact-hindsight-ekf: the shipped IMPACT models (the paper's on System 1's states, its "
                         "per-region ablation, the planner-taught one on the physics predictor's EKF states, the "
                         "paper's relabelled in hindsight on System 1's, the same on an EKF's run beside System 1's "
                         "EMA; an EKF-trained model under System 1 reads such an EKF); act / act-vision / dp / "
                         "dp-vision: the shipped baselines (ACT and Diffusion "
                         "Policy, on System 1's states; their chunk of joint targets is decided once and acts after "
                         "its latency); or a checkpoint of any of them")
    ev.add_argument("--predictor", choices=("system1", "physics", "rnn"), default=None,
                    help="the hit-point predictor (default physics: the EKF and our physics)")
    ev.add_argument("--system2", default=None, metavar="shipped|none|PATH",
                    help="System 2's correction (default none)")
    ev.add_argument("--scenario", default=None,
                    help="shot source (default launcher-center-v0); see 'spikepingpong scenarios'")
    ev.add_argument("--shots", type=positive_int, default=None, help="shots (default 100)")
    ev.add_argument("--seed", type=int, default=None, help="session seed (default 8000, never a training seed)")
    ev.add_argument("--sequence", action="store_true", help="the paper's random-target sequence")
    ev.add_argument("--follow-through", type=float, default=None, metavar="S",
                    help="keep the swing's contact velocity S seconds past the planned hit (0..0.2; default 0, as "
                         "the shipped models were trained)")
    ev.add_argument("--camera", choices=("rendered", "model"), default=None,
                    help="rendered frames through the detector (default), or the camera model")
    ev.add_argument("--no-side-timing", action="store_true",
                    help="under System 1, time the plans of a stroke policy that reads an EKF's states by System 1 "
                         "and System 2, as the paper, not by that EKF's physics prediction (the default)")
    ev.add_argument("--out", default=None, help="write summary.json and landings.png into this folder")
    ev.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    ev.add_argument("--no-progress", action="store_true", help="no progress bar")
    cluster_options(ev, resume="the --out folder's .pending folder")
    ev.set_defaults(func=_cmd_eval)
    esub = ev.add_subparsers(dest="what", metavar="[contact]", required=False,
                             help="optional: 'contact', the paper's hit-point prediction table")
    c = esub.add_parser(
        "contact", help="the paper's hit-point prediction table: contact offset per predictor",
        description="Run the same launcher shots with each hit-point predictor (System 1, System 1 + System 2, "
                    "the physics predictor, physics + its System 2; a row whose model is not shipped is named and "
                    "left out) and report the contact offset on the paddle (the simulator's exact contact point, "
                    "mm): MAE and RMSE overall and per axis, and the hit rate, beside the paper's figures. "
                    "Use seeds no training used (the default 7000 is).")
    # SUPPRESS: an option given before 'contact' (to 'eval') is not overwritten by this parser's default
    c.add_argument("--shots", type=positive_int, default=argparse.SUPPRESS, help="shots per predictor (default 200)")
    c.add_argument("--seed", type=int, default=argparse.SUPPRESS,
                   help="session seed (default 7000, never a training seed)")
    c.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                   help="one JSON object: a key per predictor and 'paper'")
    c.add_argument("--no-progress", action="store_true", default=argparse.SUPPRESS, help="no progress bar")
    cluster_options(c)
    c.set_defaults(func=_cmd_eval_contact)


def _cmd_train_rnn(args: argparse.Namespace) -> int:
    from spikepingpong.perception.rnn import SHIPPED
    from spikepingpong.training.rnn import fit_and_save

    dataset = input_dir(args.dataset, "dataset folder")
    out = _checkpoint_out(args, [SHIPPED], "train-rnn", "rnn_hit.npz")
    say = (lambda *a: None) if args.json else (lambda e, tl, vl: print(
        f"  epoch {e + 1:4d}: train {tl:.4f}, validation {vl:.4f}", file=sys.stderr) if e % 10 == 0 else None)
    try:
        result = fit_and_save(dataset, out, epochs=args.epochs, seed=args.seed, progress=say)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    card = result["card"]
    if args.json:
        print(json.dumps({"out": str(out), "card": card}, allow_nan=False))
        return 0
    for part, f in card["figures"].items():
        print(f"{part}: crossing point MAE {f['point_mae_mm']:.1f} mm, time MAE {f['time_mae_ms']:.1f} ms, "
              f"n = {f['n']} (against the RGB-D measured crossing)")
    print(f"wrote {out}")
    return 0


def _cmd_train_camera_model(args: argparse.Namespace) -> int:
    from spikepingpong.atomic import atomic_write_json, json_safe
    from spikepingpong.runtime.camera_fit import fit_from_sessions
    from spikepingpong.runtime.parallel import ParallelError, open_executor
    from spikepingpong.runtime.progress import shot_progress
    from spikepingpong.sim.camera_model import SHIPPED

    out = Path(args.out) if args.out else None
    if out is None or out.resolve() == SHIPPED.resolve():
        if not args.replace_shipped:
            raise CliError("--out FILE.json is required (writing the shipped model needs --replace-shipped)")
        out = SHIPPED
    make_parent(out)
    try:
        with shot_progress("fitting", args.shots, enabled=not args.no_progress) as tick, \
                open_executor(cluster_spec(args)) as ex:
            model, info = fit_from_sessions(args.shots, args.seed, args.scenario, executor=ex,
                                            progress=lambda i, shot: tick(shot))
    except ParallelError as exc:
        raise CliError(str(exc)) from None
    atomic_write_json(out, json_safe(model.to_json()))
    n = {k: len(v) for k, v in model.residuals.items()}
    print(f"{info['frames']} frames with the ball in view, {sum(n.values())} residuals kept in {len(n)} bins, "
          f"miss rate {100 * float((model.miss_rate).max()):.1f} % at most; "
          f"{info['false_detections_without_a_ball']} detections in frames without a ball")
    print(f"wrote {out}")
    return 0


def add_train_camera_model(trsub) -> None:
    t = trsub.add_parser(
        "camera-model", help="fit the camera model (collect --camera model) on rendered sessions",
        description="Run rendered launcher shots through the whole loop (System 1, the fixed stroke) and measure "
                    "what the detector and the depth image got wrong in every frame with the ball in view: the "
                    "joint pixel, radius and depth error per bin of motion blur and distance, and the miss rate "
                    "per bin of blur and of the share of the ball the arm hides. Writes the model as JSON "
                    "(`bench camera-model` compares it with the rendered path on other shots).")
    t.add_argument("--shots", type=positive_int, default=60, help="rendered shots to fit on (default 60)")
    t.add_argument("--seed", type=int, default=30_000, help="session seed (default 30000, the shipped model's)")
    t.add_argument("--scenario", default="launcher-center-v0", help="shot source (default launcher-center-v0)")
    t.add_argument("--out", default=None, help="the model file (.json)")
    t.add_argument("--replace-shipped", action="store_true", help="allow writing the packaged model")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    cluster_options(t)
    t.set_defaults(func=_cmd_train_camera_model)


def add_train_rnn(trsub) -> None:
    t = trsub.add_parser(
        "rnn", help="the paper's RNN-based hit predictor, on a recorded dataset",
        description="Train an Elman RNN over the last 10 filtered states to predict where and when the ball "
                    "crosses the hitting plane, on the RGB-D measurements' own crossing (what a team without a "
                    "spike camera has), split by episode as System 2. Writes the checkpoint (.npz) with its card.")
    _training_options(t, "rnn_hit.npz", 60, "one JSON object: the model card", progress=False)
    t.set_defaults(func=_cmd_train_rnn)


def _cmd_train_impact(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from spikepingpong.perception.impact import POLICY_NAMES, SHIPPED
    from spikepingpong.training.impact import fit_and_save

    dataset = input_dir(args.dataset, "dataset folder")
    stem = {"onehot": "impact", "per-region": "impact_per_region", "landing": "impact_landing"}[args.variant]
    # impact_hindsight.npz and impact_hindsight_ekf.npz: the shipped
    name = f"{stem}{'_hindsight' if args.relabel == 'hindsight' else ''}{'_ekf' if args.context == 'ekf' else ''}.npz"
    out = _checkpoint_out(args, list(SHIPPED.values()), "train-impact", name)
    models = 4 if args.variant == "per-region" else 1
    curve: list[str] = []
    with Progress(TextColumn("training IMPACT"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  TextColumn("{task.fields[last]}"), disable=args.json or args.no_progress, transient=True) as bar:
        task = bar.add_task("epochs", total=args.epochs * models, last="")

        def progress(which: str, epoch: int, tl: float, vl: float, mae: float) -> None:
            bar.update(task, advance=1, last=f"{which}: val MAE {mae:.2f} deg")
            if epoch % max(1, args.epochs // 10) == 0 or epoch == args.epochs - 1:
                curve.append(f"  {which} epoch {epoch + 1:4d}: train {tl:.4f}, validation {vl:.4f} "
                             f"(MAE {mae:.2f} deg)")

        init = None
        if args.init is not None:
            init = (SHIPPED[POLICY_NAMES[args.init]] if args.init in POLICY_NAMES
                    else input_file(args.init, "IMPACT checkpoint"))
        result = _fit_or_fail(fit_and_save, dataset, out, variant=args.variant, teacher=args.teacher,
                              epochs=args.epochs, batch=args.batch, seed=args.seed, progress=progress,
                              max_train=args.max_train, init=init, lr=args.lr, max_demos=args.max_demos,
                              relabel=args.relabel, stride=args.stride, context=args.context)
    card = result["card"]
    if _json_result(args, out, result):
        return 0
    print("validation curve:\n" + "\n".join(curve), file=sys.stderr)
    c = card["split"]["counts"]
    what = "demonstrations"
    if card["relabel"]["method"] == "hindsight":
        r = card["relabel"]
        print(f"hindsight: {r['demonstrations']} demonstrations relabelled for every region, {r['relabelled']} "
              f"labels kept from {r['from_demonstrations']} of them, dropped {r['dropped_pairs']}")
        what = "labels"
    print(f"{sum(c.values())} {what} (train {c['train']}, validation {c['val']}, test {c['test']}), teacher "
          f"{card['teacher']}, predictor {card['predictor']}, per region {card['by_region']}")
    for part, label in (("val", "validation"), ("test", "test (held out)")):
        f = card["figures"].get(part)
        if f:
            mae = ", ".join(f"{a:.2f}" for a in f["mae_deg"])
            base = ", ".join(f"{a:.2f}" for a in f["mae_deg_mean_stroke"])
            unit = "axes 3, 5, 6 (deg)" + (" and the swing speed (m/s)" if len(f["mae_deg"]) > 3 else "")
            print(f"{label}: stroke MAE ({mae}) on {unit}; the mean stroke's ({base}); n = {f['n']}")
    print(f"wrote {out} (model card inside, and {Path(out).with_suffix('.card.json').name}, "
          f"{Path(out).with_suffix('.history.png').name} beside it). Success on the table: 'spikepingpong eval "
          f"--policy {out}'")
    return 0


def add_train_impact(trsub) -> None:
    t = trsub.add_parser(
        "impact", help="IMPACT, the imitation stroke policy, on recorded demonstrations",
        description="Read the demonstrations of a dataset recorded by 'collect --stroke random' (the paper's "
                    "random-perturbation strokes: those whose return landed on the opponent's half, labelled by the "
                    "region they landed in, as the landing camera measured it) or 'collect --stroke planner' (the "
                    "planner's strokes, labelled by the region aimed at): the context of the last plan (10 filtered "
                    "states, the joints) and the stroke's adjustment from (15, 60, 0) deg. Split by episode (70/15/15, "
                    "a fixed hash, written to meta/impact_split.json), train (Adam 1e-3, cosine annealing, batch 4 "
                    "as in the paper), keep the epoch with the lowest validation loss and report the held-out part. "
                    "Writes the checkpoint (.npz: weights, normalisers, config, model card) atomically, the card as "
                    "JSON and the curves as a plot beside it.")
    _training_options(t, "impact.npz, impact_per_region.npz or impact_landing.npz; with --relabel hindsight "
                         "impact_hindsight.npz (or the variant's _hindsight), with --context ekf _ekf after it", 100,
                      "one JSON object: the model card and the curves")
    t.add_argument("--variant", choices=("onehot", "per-region", "landing"), default="onehot",
                   help="onehot: one model, the target region a token (default, the paper's); per-region: one model "
                        "per region, as the paper's released code (an ablation); landing: one model, the target a "
                        "point, each demonstration given the point its return landed on (beyond the paper: it learns "
                        "where a stroke sends this ball, not only which quarter; a region is aimed at its centre)")
    t.add_argument("--teacher", choices=("random", "planner"), default=None,
                   help="whose strokes (default: what the episodes recorded)")
    t.add_argument("--relabel", choices=("none", "hindsight"), default="none",
                   help="none: the paper's labels (default); hindsight: each random demonstration relabelled for "
                        "all four regions, the stroke and swing speed that our physics says would have moved its "
                        "measured landing to the region's centre (beyond the paper: the region's mean stroke mixes "
                        "drives and lobs and lands long of the short targets)")
    t.add_argument("--stride", type=positive_int, default=None,
                   help="the K = 10 trajectory rows this many accepted states apart, the newest last (default 1: the "
                        "last 10, 0.15 s at 60 Hz; up to 8; a fine-tuned model keeps its own). Beyond the paper, which "
                        "does not say how far apart its states are: a longer look shows the spin and the bounce")
    t.add_argument("--context", choices=("recorded", "ekf"), default=None,
                   help="recorded: the filter states the episodes recorded, their predictor's (default; a fine-tuned "
                        "model keeps its own); ekf: our EKF's states and spin, run again on the recorded "
                        "measurements, for a model that reads an EKF run beside System 1's EMA (beyond the paper: "
                        "System 1 and System 2 still place the paddle; the stroke sees the ball's spin)")
    t.add_argument("--batch", type=positive_int, default=4, help="minibatch (default 4, the paper's)")
    t.add_argument("--max-train", type=positive_int, default=None,
                   help="use only the first N training demonstrations (for the curve against dataset size)")
    t.add_argument("--init", default=None, metavar="impact|impact-hindsight|...|PATH",
                   help="fine-tune this model (a shipped IMPACT by its policy name, or a checkpoint) instead of "
                        "training from scratch: "
                        "its weights are the start, its normalisers and shape are kept (the human-player adaptation)")
    t.add_argument("--lr", type=float, default=None, help="learning rate (default 1e-3; 3e-4 with --init)")
    t.add_argument("--max-demos", type=positive_int, default=None,
                   help="only the dataset's first N demonstrations, in recording order, before the split (the paper "
                        "fine-tunes on 100 of one player)")
    t.set_defaults(func=_cmd_train_impact)
