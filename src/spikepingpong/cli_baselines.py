"""`spikepingpong train act|dp`: the paper's baselines, ACT and Diffusion Policy, on IMPACT's demonstrations."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spikepingpong.cli_checks import CliError, input_dir, positive_int
from spikepingpong.cli_system2 import _checkpoint_out, _fit_or_fail, _json_result, _training_options

NAMES = {"act": "ACT", "dp": "Diffusion Policy"}


def add_train_baselines(trsub) -> None:
    from spikepingpong.training.baselines import DEFAULT_BATCH, DEFAULT_EPOCHS, DEFAULT_LR

    about = {
        "act": "a conditional VAE Transformer over [z, joints, ball state, target (, image cells)] whose decoder "
               "predicts the chunk; L1 + 10 KL, AdamW 1e-4",
        "dp": "a 1-D conditional U-Net (FiLM, GroupNorm, Mish) trained as a DDPM (100 steps, squared-cosine "
              "schedule, epsilon prediction) and sampled by DDIM in 10 steps, with an EMA copy; AdamW 1e-4",
    }
    for kind in ("act", "dp"):
        t = trsub.add_parser(
            kind, help=f"{NAMES[kind]}, the paper's baseline, on IMPACT's demonstrations",
            description=f"Train {NAMES[kind]} ({about[kind]}) on the random-perturbation demonstrations of a "
                        "dataset recorded by 'collect --stroke random' (IMPACT's: the returns that landed on the "
                        "opponent's half, labelled by the region they landed in; IMPACT's split rule, written to "
                        "meta/baselines_split.json). Its action is a chunk of joint targets: the commands the arm "
                        "was sent from the decision frame on, 56 rows 16 ms apart. --vision adds the decision "
                        "frame's colour image (record it with 'collect --images'). Writes the checkpoint (.npz: "
                        "inference weights, normalisers, config, model card with the held-out chunk error and the "
                        "measured latency) atomically, the card as JSON and the curves as a plot beside it.")
        _training_options(t, f"{kind}.npz or {kind}_vision.npz", DEFAULT_EPOCHS[kind],
                          "one JSON object: the model card and the curves")
        t.add_argument("--vision", action="store_true",
                       help="with vision: the decision frame's image through a small CNN trained from scratch")
        t.add_argument("--batch", type=positive_int, default=DEFAULT_BATCH[kind],
                       help=f"minibatch (default {DEFAULT_BATCH[kind]})")
        t.add_argument("--lr", type=float, default=DEFAULT_LR[kind],
                       help=f"AdamW's learning rate (default {DEFAULT_LR[kind]:g})")
        t.set_defaults(func=_cmd_train_baseline, kind=kind)


def _cmd_train_baseline(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from spikepingpong.models.chunk_policy import SHIPPED
    from spikepingpong.training.baselines import fit_and_save

    kind = args.kind
    if not (0 < args.lr < 1):
        raise CliError(f"--lr: expected a learning rate in (0, 1), got {args.lr}")
    dataset = input_dir(args.dataset, "dataset folder")
    name = f"{kind}_vision.npz" if args.vision else f"{kind}.npz"
    out = _checkpoint_out(args, list(SHIPPED.values()), f"train-{kind}", name)
    curve: list[str] = []
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  TextColumn("{task.fields[last]}"), disable=args.json or args.no_progress, transient=True) as bar:
        read = bar.add_task("reading episodes", total=None, last="")
        train = bar.add_task(f"training {NAMES[kind]}", total=args.epochs, last="", visible=False)

        def on_episode(i: int, n: int) -> None:
            bar.update(read, completed=i, total=n)

        def progress(epoch: int, tl: float, vl: float) -> None:
            bar.update(read, visible=False)
            bar.update(train, advance=1, visible=True, last=f"validation {vl:.4f}")
            if epoch % max(1, args.epochs // 10) == 0 or epoch == args.epochs - 1:
                curve.append(f"  epoch {epoch + 1:4d}: train {tl:.4f}, validation {vl:.4f}")

        result = _fit_or_fail(fit_and_save, dataset, out, kind, vision=args.vision, epochs=args.epochs,
                              seed=args.seed, progress=progress, extract_progress=on_episode, batch=args.batch,
                              lr=args.lr)
    card = result["card"]
    if _json_result(args, out, result):
        return 0
    print("validation curve:\n" + "\n".join(curve), file=sys.stderr)
    c = card["split"]["counts"]
    print(f"{card['model']}: {card['params']:,} parameters; {sum(c.values())} demonstrations (train {c['train']}, "
          f"validation {c['val']}, test {c['test']}), per region {card['by_region']}; kept epoch {card['best_epoch']}")
    for part, label in (("val", "validation"), ("test", "test (held out)")):
        f = card["figures"].get(part)
        if f:
            print(f"{label}: chunk MAE {f['mae_deg_all']:.2f} deg per joint and row (the mean chunk's "
                  f"{f['mae_deg_mean_chunk']:.2f}); n = {f['n']}")
    p50, p90 = card["latency_p50_s"] * 1000, card["latency_p90_s"] * 1000
    print(f"one decision on one core: p50 {p50:.2f} ms, p90 {p90:.2f} ms (p90 charged on the simulated clock)")
    print(f"wrote {out} (model card inside, and {Path(out).with_suffix('.card.json').name}, "
          f"{Path(out).with_suffix('.history.png').name} beside it). Success on the table: 'spikepingpong eval "
          f"--policy {out}'")
    return 0
