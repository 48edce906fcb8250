"""The `spikepingpong` command: a thin layer over the library (STYLE 12). Every subcommand's work is
callable from Python; this module only parses, dispatches and prints."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from spikepingpong import __version__
from spikepingpong.cli_baselines import add_train_baselines
from spikepingpong.cli_cameras import add_cameras_command
from spikepingpong.cli_checks import (
    CliError,
    check_policy,
    cluster_options,
    cluster_spec,
    host,
    input_dir,
    input_file,
    make_parent,
    nonnegative_int,
    output_dir,
    output_file,
    port,
    positive_float,
    positive_int,
)
from spikepingpong.cli_identify import add_identify_command
from spikepingpong.cli_reproduce import add_reproduce_command
from spikepingpong.cli_system2 import (
    add_eval_commands,
    add_train_camera_model,
    add_train_impact,
    add_train_rnn,
    add_train_system2,
)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")  # what cv2.imencode writes by its suffix


def _detector(args: argparse.Namespace):
    """The detector the controller uses: the classical one, or the learned one from --detector-weights."""
    if getattr(args, "detector_weights", None) is None:
        return None
    from spikepingpong.perception.learned import LearnedDetector

    path = input_file(args.detector_weights, "weights file")
    try:
        return LearnedDetector(path)
    except Exception as exc:  # torch raises many kinds for a file that is not a checkpoint
        raise CliError(f"{path}: not a learned-detector checkpoint ({type(exc).__name__}: {exc})") from None


def _system2(args: argparse.Namespace) -> str:
    """--system2, checked now: 'shipped' (the default where a model ships for the predictor), 'none' or a path."""
    from spikepingpong.perception.system2 import SHIPPED, load_correction

    spec = args.system2
    if spec is None:
        shipped = SHIPPED.get(args.predictor)
        spec = "shipped" if shipped is not None and shipped.is_file() else "none"
    elif spec not in ("shipped", "none"):
        input_file(spec, "System 2 checkpoint")
    try:
        load_correction(spec, args.predictor)
    except ValueError as exc:
        raise CliError(f"--system2 {spec}: {exc}") from None
    return spec


def _policy(args: argparse.Namespace) -> str:
    """--policy, checked now: default IMPACT where a model ships for the predictor's filter, else fixed."""
    from spikepingpong.runtime.session import STROKE_POLICIES

    spec = args.policy
    if spec is None:  # the shipped IMPACT trained under this predictor (its recorded one), if there is one
        from spikepingpong.perception.impact import POLICY_NAMES, SHIPPED, ImpactModel

        for name in ("impact-hindsight-ekf", "impact-hindsight", "impact", "impact-planner"):  # the best first
            path = SHIPPED[POLICY_NAMES[name]]
            if path.is_file() and ImpactModel(path).config.predictor == args.predictor:
                return name
        return "fixed"
    if spec not in STROKE_POLICIES:
        input_file(spec, "IMPACT, ACT or Diffusion Policy checkpoint")
    check_policy(spec, args.predictor, getattr(args, "system2", None))
    return spec


def _cmd_demo(args: argparse.Namespace) -> int:
    from spikepingpong.runtime.demo import print_demo, run_demo
    from spikepingpong.runtime.parallel import ParallelError

    output_dir(args.out)
    if args.camera == "model" and args.detector_weights is not None:
        raise CliError("--detector-weights: the camera model has no images to detect in; use --camera rendered")
    try:
        result = run_demo(shots=args.shots, seed=args.seed, out=args.out, scenario=args.scenario,
                          backend=args.backend, predictor=args.predictor, spike=not args.no_spike, record=args.record,
                          gif=not args.no_gif, progress=not args.no_progress, detector=_detector(args),
                          system2=_system2(args), policy=_policy(args), cluster=cluster_spec(args),
                          camera=args.camera, video=not args.no_video)
    except ParallelError as exc:
        raise CliError(str(exc)) from None
    print_demo(result)
    return 0


def _cmd_dataset_info(args: argparse.Namespace) -> int:
    from spikepingpong.data.dataset import DatasetError, describe

    path = input_dir(args.path, "dataset folder")
    try:
        d = describe(path, check=args.check)
    except DatasetError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print(json.dumps(d))
        return 1 if d.get("problems") else 0
    print(f"{d['path']}: {d['episodes']} episodes, {d['frames']} frames at {d['fps']} Hz "
          f"({d['format']}, LeRobot {d['codebase_version']} layout)")
    print(f"outcomes: {', '.join(f'{k} {v}' for k, v in sorted(d['outcomes'].items()))}")
    print(f"spike recordings: {d['spike_recordings']}, measured contact-offset labels: {d['spike_labels']}")
    print(f"tasks: {'; '.join(d['tasks'])}")
    print(f"features: {', '.join(d['features'])}")
    if args.check:
        for problem in d["problems"]:
            print(f"spikepingpong: problem: {problem}", file=sys.stderr)
        print(f"check: {len(d['problems'])} problem(s) in {d['episodes']} episodes"
              + ("" if d["problems"] else ": every indexed file opens and holds the rows the index says"))
        return 1 if d["problems"] else 0
    return 0


def _cmd_flights(args: argparse.Namespace) -> int:
    from spikepingpong.runtime.flights import print_flights, run_flights

    output_dir(args.out)
    result = run_flights(shots=args.shots, seed=args.seed, out=args.out, scenario=args.scenario,
                         progress=not args.no_progress)
    print_flights(result)
    return 0


def _image_size(args: argparse.Namespace) -> tuple[int, int] | None:
    """--images / --image-size WxH, checked: the size the colour images are recorded at, or None."""
    from spikepingpong.data.images import DEFAULT_IMAGE_SIZE, validate_size

    if args.image_size is not None and not args.images:
        raise CliError("--image-size: give --images too (images are recorded only when asked)")
    if not args.images:
        return None
    if args.camera != "rendered":
        raise CliError("--images: the camera model draws no images; record them with --camera rendered")
    if args.image_size is None:
        return DEFAULT_IMAGE_SIZE
    try:
        w, h = (int(x) for x in args.image_size.lower().split("x"))
        return validate_size((w, h))
    except ValueError as exc:
        raise CliError(f"--image-size {args.image_size}: expected WIDTHxHEIGHT in px, e.g. 160x120 ({exc})") from None


def _cmd_collect(args: argparse.Namespace) -> int:
    from spikepingpong.data.dataset import DatasetError, recorded_shots
    from spikepingpong.runtime.controller import ControllerConfig
    from spikepingpong.runtime.parallel import PENDING, ParallelError, PendingRun, open_executor
    from spikepingpong.runtime.progress import shot_progress
    from spikepingpong.runtime.session import SessionConfig, make_recorder, run_session
    from spikepingpong.sim import make_scenario

    make_scenario(args.scenario)
    output_dir(args.out)
    if args.camera == "model" and args.detector_weights is not None:
        raise CliError("--detector-weights: the camera model has no images to detect in (it was fitted on the "
                       "classical detector); use --camera rendered")
    image_size = _image_size(args)
    detector = _detector(args)  # every check before the dataset's folder is made
    spec = cluster_spec(args)
    resume = getattr(args, "resume", False)
    try:
        system2 = _system2(args)
        # refuses a folder it would harm
        recorder = make_recorder(args.out, args.scenario, args.seed, args.predictor, system2, args.stroke,
                                 camera=args.camera, image_size=image_size)
        done = recorded_shots(args.out).get(args.seed, set())
    except DatasetError as exc:
        raise CliError(str(exc)) from None
    first, episodes = (max(done) + 1 if done else 0), args.episodes  # appending continues this seed's shots
    if resume:
        old = PendingRun.stored(Path(args.out) / PENDING)
        if old is None:
            raise CliError(f"--resume: {args.out} holds no interrupted collect run")
        if old.get("seed") != args.seed:
            raise CliError(f"--resume: the interrupted run was seed {old.get('seed')}, not --seed {args.seed}")
        first, episodes = int(old["first"]), int(old["shots"])
        if episodes != args.episodes:
            print(f"--resume: the interrupted run was {episodes} episodes; --episodes {args.episodes} is ignored")
        left = sum(i not in done for i in range(first, first + episodes))
        print(f"{args.out}: resuming shots {first}..{first + episodes - 1} of seed {args.seed} ({left} to record)")
    elif done:
        print(f"{args.out}: appending shots {first}..{first + episodes - 1} of seed {args.seed} "
              f"(shots {min(done)}..{max(done)} are recorded)")
    config = SessionConfig(shots=episodes, seed=args.seed, scenario=args.scenario, backend=args.backend,
                           spike=not args.no_spike, measure_spikes=not args.no_spike, stroke=args.stroke,
                           targets=args.targets, controller=ControllerConfig(predictor=args.predictor), first=first,
                           system2=system2, camera=args.camera, image_size=image_size,
                           spike_trigger=args.spike_trigger)
    try:
        with shot_progress("collecting", episodes, enabled=not args.no_progress) as tick, \
                open_executor(spec) as ex:
            result = run_session(config, recorder=recorder, detector=detector, executor=ex, resume=resume,
                                 progress=lambda i, shot: tick(shot))
    except ParallelError as exc:
        raise CliError(str(exc)) from None
    s = result.summary
    print(f"recorded {episodes} episodes to {args.out}: hit {s['hit_rate']:.0%}, returned {s['return_rate']:.0%}, "
          f"spike labels {s['spike_labels']['measured']}")
    return 0


def _held_out_only(throws: list, pset, path) -> list:
    """The throws `pset` held out of its identification (its provenance names them and the file's hash)."""
    from spikepingpong.eval.identify import _sha256

    name = Path(path).name
    known = {f["file"]: f.get("sha256") for f in pset.provenance.get("files", [])}
    if name not in known:
        raise CliError(f"{path}: {pset.name!r} was not identified from a file of this name, so none of its "
                       "throws is held out of it (drop --held-out)")
    if known[name] is not None and known[name] != _sha256(path):
        raise CliError(f"{path}: not the file {pset.name!r} was identified from (its content differs); "
                       "the held-out throws are named for that file")
    held = set(pset.provenance.get("held_out", []))
    keep = [th for th in throws if th.source in held]
    if not keep:
        raise CliError(f"{path}: none of these throws was held out of {pset.name!r}")
    return keep


def _cmd_validate_trajectories(args: argparse.Namespace) -> int:
    from spikepingpong.eval import TrajectoryError, load_throws, validate
    from spikepingpong.eval.trajectories import MPI_TABLE_Z
    from spikepingpong.physics.sets import resolve

    try:
        throws, errors = load_throws(args.path, frame=args.frame,
                                     table_z=MPI_TABLE_Z if args.table_z is None else args.table_z)
    except TrajectoryError as exc:
        raise CliError(str(exc)) from None
    for e in errors:
        print(f"spikepingpong: skipped {e}", file=sys.stderr)
    if not throws:
        raise CliError(f"{args.path}: no usable throws ({len(errors)} skipped, reasons above)")
    pset = resolve(args.params)
    throws = _held_out_only(throws, pset, args.path) if args.held_out else throws
    spin = "free" if args.fit_spin else args.spin
    plot_dir = output_dir(args.plot, "--plot") if args.plot else None
    try:
        result = validate(throws, params=pset.params, spin=spin, spin_priors=pset.spin_priors)
    except ValueError as exc:
        raise CliError(f"{args.path}: {exc}") from None
    result["skipped"] = errors
    result["params"] = pset.name
    held = set(pset.provenance.get("fitted", []))
    result["fitted_with_these_throws"] = sum(th.source in held for th in throws)
    if plot_dir is not None:
        from spikepingpong.eval.validate_plots import plot_throws

        result["plots"] = [str(p) for p in plot_throws(throws, pset, spin, plot_dir)]
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{Path(args.path).name}: error where the ball crosses the plane 0.2 m before its last sample "
                    f"(fit on the first {result['window_s']:.2f} s)")
    for col in ("model", "median mm", "p90 mm", "max mm", "throws", "fit RMS mm"):
        t.add_column(col, justify="right")
    rows = [("ours", f"ours ({pset.name}, spin: {spin})"), ("paper_system1", "paper System 1 (drag-free)")]
    for key, label in rows:
        s = result[key]
        t.add_row(label, f"{s['median_mm']:.1f}", f"{s['p90_mm']:.1f}", f"{s['max_mm']:.1f}", str(s["n"]),
                  f"{s.get('fit_rms_mm', float('nan')):.2f}")
    Console().print(t)
    print("by fit window: " + ", ".join(f"{w} s {v['median_mm']:.1f} mm" for w, v in result["by_window"].items()))
    print("by spin method: " + ", ".join(f"{m} {v['median_mm']:.1f} mm" for m, v in result["spin_methods"].items()))
    if result["launcher_prior_used"]:
        print(f"{result['launcher_prior_used']} throw(s) used the spin prior identified for their launcher settings")
    if result["fitted_with_these_throws"]:
        print(f"note: {result['fitted_with_these_throws']} of these throws were used to identify {pset.name!r}: "
              "their figure is not a held-out one")
    ratio = result["paper_system1"]["median_mm"] / result["ours"]["median_mm"]
    print(f"our median error is {ratio:.1f}x smaller than the drag-free model's")
    if plot_dir is not None:
        print(f"plots in {plot_dir}")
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
        if name == "policies" and args.device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise CliError("--device cuda: torch sees no CUDA device here (this build or machine has none)")
        kwargs = {"spike": {"contacts": args.contacts}, "policies": {"device": args.device}}.get(name, {})
        results[name] = res = run(**kwargs)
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

    if not args.duration > 0:
        raise CliError(f"--duration: expected seconds > 0, got {args.duration}")

    net = NetworkImpairment(delay=args.delay_ms / 1000.0, loss=args.loss, reorder=args.reorder)
    robot = FakeRobot(port=args.port, host=args.host, network=net, seed=args.seed)
    print(f"fake IRB 120 controller: EgmRobot every 4 ms to {args.host}:{args.port} for {args.duration:.1f} s "
          f"(delay {args.delay_ms:.1f} ms, loss {args.loss:.0%}, reorder {args.reorder:.0%})", flush=True)
    robot.run(args.duration)
    st = robot.stats
    print(f"sent {st.sent} packets, got {st.replies} replies ({st.bad_replies} unusable); "
          f"final joints {np.round(np.degrees(robot.servo.q), 3).tolist()} deg")
    if st.replies == 0:
        print(f"nothing answered on {args.host}:{args.port}: run the PC's side there, e.g. "
              f"'spikepingpong egm hold --port {args.port}'")
    return 0


def _cmd_egm_hold(args: argparse.Namespace) -> int:
    import time

    from spikepingpong.control.arm import ArmFault, JointCommand
    from spikepingpong.control.egm import EgmArm

    if not (args.duration > 0 and args.connect_timeout > 0):
        raise CliError(f"--duration and --connect-timeout: expected seconds > 0, got {args.duration}, "
                       f"{args.connect_timeout}")

    try:
        arm = EgmArm(port=args.port, host=args.host, connect_timeout=args.connect_timeout,
                     robot_host=args.robot_host, robot_port=args.robot_port)
        arm.connect()
    except (OSError, ValueError, TimeoutError) as exc:
        raise CliError(f"egm hold: {exc}") from None
    assert arm.endpoint is not None
    q = arm.read_state().q
    peer = arm.endpoint.peer
    print(f"holding the robot at {peer[0]}:{peer[1]} at {np.round(np.degrees(q), 2).tolist()} deg through the "
          f"safety gate for {args.duration:.1f} s", flush=True)
    end = time.monotonic() + args.duration
    try:
        while time.monotonic() < end:
            arm.send_command(JointCommand(q))
            time.sleep(0.004)
    except ArmFault as exc:
        raise CliError(f"egm hold: {exc}") from None
    finally:
        st, faults = arm.endpoint.stats, arm.faults()
        arm.disconnect()
    print(f"answered {st.answered} robot packets; faults: " + ", ".join(f"{k} {v}" for k, v in faults.items()))
    return 0


_MAGIC = {b"\x89PNG": "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"GIF8": "a GIF image",
          b"\x89HDF": "an HDF5 file", b"PK\x03\x04": "a zip archive", b"{": "JSON text"}


def _sidecar(path: Path) -> dict:
    """FILE.json beside a spike recording (collect and simulate-contact write it), or {}."""
    side = path.with_suffix(".json")
    if not side.is_file():
        return {}
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError) as exc:
        raise CliError(f"{side}: not a readable sidecar ({exc})") from None
    if "principal_px" not in meta and "cx" in meta and "cy" in meta:  # files written before the keys were one
        meta["principal_px"] = [meta["cx"], meta["cy"]]
    return meta if isinstance(meta, dict) else {}


def _open_dat(args: argparse.Namespace):
    import warnings

    from spikepingpong.spike import DatFile, SpikeFormatError

    path = input_file(args.file, "spike recording")
    with path.open("rb") as fh:
        head = fh.read(8)
    for magic, kind in _MAGIC.items():
        if head.startswith(magic):
            raise CliError(f"{path}: this is {kind}, not a spike .dat recording")
    meta = _sidecar(path)
    args.height = args.height or meta.get("height")
    args.width = args.width or meta.get("width")
    try:
        args.rate = args.rate or float(meta.get("rate_hz") or 20000.0)
        args.height = None if args.height is None else int(args.height)
        args.width = None if args.width is None else int(args.width)
    except (TypeError, ValueError):
        raise CliError(f"{path.with_suffix('.json')}: height, width and rate_hz must be numbers") from None
    if args.height is None or args.width is None:
        raise CliError(f"{path}: give --height and --width (no {path.with_suffix('.json').name} beside it says)")
    if meta and (meta.get("height"), meta.get("width")) not in ((args.height, args.width), (None, None)):
        print(f"spikepingpong: warning: --height/--width {args.height}x{args.width} differ from the sidecar's "
              f"{meta.get('height')}x{meta.get('width')}", file=sys.stderr)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            f = DatFile(path, args.height, args.width, layout=args.layout, strict=not args.allow_partial)
        except SpikeFormatError as exc:
            hint = "" if args.allow_partial else " (--allow-partial reads the whole frames of a cut-off file)"
            raise CliError(f"{exc}{hint}") from None
    for w in caught:
        print(f"spikepingpong: warning: {w.message}", file=sys.stderr)
    args.sidecar = meta
    return f


def _cmd_spike(args: argparse.Namespace) -> int:
    from spikepingpong.runtime.runs import atomic_write_bytes
    from spikepingpong.spike import geometry_warning, psnr, tfi, tfp

    if args.action == "view":
        out = output_dir(args.out)
    elif args.action == "reconstruct":
        out = output_file(args.out, suffixes=IMAGE_SUFFIXES)
    f = _open_dat(args)
    centre = len(f) // 2
    mean = f.window_mean(centre, min(20, centre))
    warn = geometry_warning(mean)  # swapped --height/--width show as stripes: say so whatever the action
    if warn:
        print(f"spikepingpong: warning: {warn}", file=sys.stderr)
    if args.action == "info":
        print(f"{f.path}: {len(f)} frames of {f.height}x{f.width} ({f.layout} layout, {f.frame_bytes} bytes each), "
              f"{len(f) / args.rate * 1000:.2f} ms at {args.rate / 1000:.0f} kHz; mean spike rate "
              f"{mean.mean():.3f} per tick around frame {centre}")
        return 0
    import cv2

    if args.action in ("view", "reconstruct"):
        tick = len(f) // 2 if args.tick is None else args.tick
        if not 0 <= tick < len(f):
            raise CliError(f"--tick {tick} is outside the file's {len(f)} frames")
        if args.action == "reconstruct":
            lo, hi = max(0, tick - args.half), min(len(f), tick + args.half + 1)
            window = f.read(lo, hi)
            img = tfp(window, tick - lo, args.half) if args.method == "tfp" else tfi(f.read(0, len(f)), tick)
            truth_img = None
            if args.truth:
                truth_img = cv2.imread(str(input_file(args.truth, "image")), cv2.IMREAD_GRAYSCALE)
                if truth_img is None:
                    raise CliError(f"{args.truth}: not a readable image")
                if truth_img.shape != img.shape:
                    raise CliError(f"{args.truth}: {truth_img.shape} does not match the reconstruction's {img.shape}")
            ok, buf = cv2.imencode(out.suffix.lower(), np.clip(img, 0, 255).astype(np.uint8))
            atomic_write_bytes(make_parent(out), buf.tobytes())  # the format its suffix names
            line = f"wrote {out} ({args.method.upper()} at tick {tick})"
            if truth_img is not None:
                line += f"; PSNR {psnr(img, truth_img):.2f} dB against {args.truth} (after a gain/offset fit)"
            print(line)
            return 0
        out.mkdir(parents=True, exist_ok=True)
        lo = max(0, tick - args.count // 2)
        hi = min(len(f), lo + args.count)
        frames = []
        data = f.read(max(0, lo - args.half), min(len(f), hi + args.half))
        base = max(0, lo - args.half)
        for t in range(lo, hi):
            img = np.clip(tfp(data, t - base, args.half), 0, 255).astype(np.uint8)
            frames.append(img)
            ok, buf = cv2.imencode(".png", img)
            atomic_write_bytes(out / f"frame_{t:06d}.png", buf.tobytes())
        if args.gif:
            from PIL import Image

            images = [Image.fromarray(fr) for fr in frames]
            images[0].save(out / "window.gif", save_all=True, append_images=images[1:], duration=40, loop=0)
        print(f"wrote {len(frames)} TFP frames (ticks {lo}..{hi - 1}, half-window {args.half}) to {out}"
              + (" and window.gif" if args.gif else ""))
        return 0
    # measure: the intrinsics from the options, else from the recording's sidecar
    from spikepingpong.spike import measure_contact

    meta = args.sidecar
    f_px = args.f_px if args.f_px is not None else meta.get("f_px")
    principal = meta.get("principal_px") or [None, None]
    cx = args.cx if args.cx is not None else principal[0]
    cy = args.cy if args.cy is not None else principal[1]
    if f_px is None or cx is None or cy is None:
        raise CliError(f"measure needs the spike camera's intrinsics: --f-px, --cx and --cy (no "
                       f"{Path(args.file).with_suffix('.json').name} beside the recording gives them)")
    spikes = f.read()
    m = measure_contact(spikes, float(f_px), (float(cx), float(cy)), bayer=not args.mono)
    result = {"ok": m.ok, "reason": m.reason, "offset_mm": [float(v) for v in m.offset_mm] if m.ok else None,
              "contact_tick": m.contact_tick if m.ok else None, "confidence": m.confidence,
              "mm_per_px": m.mm_per_px if np.isfinite(m.mm_per_px) else None,
              "intrinsics": {"f_px": float(f_px), "principal_px": [float(cx), float(cy)]}}
    if args.json:
        print(json.dumps(result))
    elif m.ok:
        print(f"contact offset x {m.offset_mm[0]:+.2f} mm, y {m.offset_mm[1]:+.2f} mm (paddle coordinates, "
              f"x right, y up) at tick {m.contact_tick:.1f}; confidence {m.confidence:.2f}, "
              f"{m.mm_per_px:.3f} mm/px, face tilted {m.tilt_deg:.1f} deg to the camera")
    else:
        print(f"not measured: {m.reason}")
    return 0 if m.ok else 1


def _cmd_spike_simulate(args: argparse.Namespace) -> int:
    from spikepingpong.runtime.runs import atomic_write_json
    from spikepingpong.spike import preset, write_dat
    from spikepingpong.spike.contacts import random_contact, record

    out = output_file(args.out, suffixes=(".dat",))
    rng = np.random.default_rng(args.seed)
    contact, cam = random_contact(rng)
    spikes = record(contact, cam, preset(args.preset, bayer=True), rng.integers(2**32))
    write_dat(make_parent(out), spikes)
    # the same sidecar keys collect writes (spike measure reads either)
    truth = {"height": cam.height, "width": cam.width, "f_px": cam.f, "principal_px": [cam.cx, cam.cy],
             "rate_hz": 20000, "bayer": "bggr", "contact_tick": spikes.shape[0] / 2,
             "truth_offset_mm": contact.offset_mm.tolist(), "preset": args.preset, "seed": args.seed}
    atomic_write_json(out.with_suffix(".json"), truth)
    print(f"wrote {out} ({spikes.shape[0]} ticks of {cam.height}x{cam.width}, Bayer bggr) and "
          f"{out.with_suffix('.json')}; true offset {np.round(contact.offset_mm, 2).tolist()} mm")
    return 0


def _cmd_predict_eval(args: argparse.Namespace) -> int:
    from spikepingpong.bench.prediction import NOISE_M, RATE_HZ, recorded_flights
    from spikepingpong.eval import TrajectoryError
    from spikepingpong.perception.predict import evaluate_flight, summarise
    from spikepingpong.physics.sets import resolve

    pset = resolve(args.params)
    from spikepingpong.eval import load_throws

    try:
        throws = load_throws(args.path, frame=args.frame)[0]
    except TrajectoryError as exc:
        raise CliError(str(exc)) from None
    launch = {th.source: th.launch for th in throws}  # the EKF's spin prior: the set's, for the launcher
    keep = {th.source for th in _held_out_only(throws, pset, args.path)} if args.held_out else None
    try:
        flights = recorded_flights(args.path, seed=args.seed, frame=args.frame)
    except TrajectoryError as exc:
        raise CliError(str(exc)) from None
    if keep is not None:
        flights = [f for f in flights if f.name in keep]
    if not flights:
        raise CliError(f"{args.path}: no usable throws: none has enough samples, or none crosses the validation "
                       "plane 0.2 m before its last sample (see 'validate trajectories' for the reasons per throw)")
    per = [evaluate_flight(f, pset.params, NOISE_M, spin_prior=pset.spin_priors.for_launch(launch.get(f.name)))
           for f in flights]
    pooled = {}
    for name in ("system1", "physics"):
        errs = np.array([r[lead][name][0] for r in per for lead in r if name in r[lead]])
        pooled[name] = {"median_mm": float(np.median(errs)) if errs.size else None,
                        "p90_mm": float(np.percentile(errs, 90)) if errs.size else None, "n": int(errs.size)}
    result = {**pooled, "by_lead": summarise(per), "measurements": {"rate_hz": RATE_HZ, "noise_m": NOISE_M}}
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return 0
    print(f"{Path(args.path).name}: {len(flights)} throws at {RATE_HZ:.0f} Hz with {1000 * NOISE_M:.0f} mm noise")
    for lead, t in result["by_lead"].items():
        a, b = t["system1"], t["physics"]
        if a["n"] and b["n"]:
            spin = t.get("ekf_spin")
            spin_txt = (f"; EKF spin {spin['median_radps']} +- {spin['median_sigma_radps']} rad/s" if spin else "")
            print(f"  {lead:>6} before: System 1 {a['median_mm']:6.1f} mm (p90 {a['p90_mm']:6.1f}), "
                  f"physics {b['median_mm']:6.1f} mm (p90 {b['p90_mm']:6.1f}), n = {b['n']}{spin_txt}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    import cv2

    from spikepingpong.perception.calibration import CalibrationError, Intrinsics, calibrate_extrinsics

    if args.example:
        return _calibrate_example(output_dir(args.example, "--example"))
    if args.image is None or args.intrinsics is None:
        raise CliError("calibrate needs IMAGE and --intrinsics FILE (or --example OUT to write a pair to try)")
    out = output_file(args.out, suffixes=(".json",)) if args.out else None
    try:
        intr = Intrinsics.load(input_file(args.intrinsics, "intrinsics file"))
    except CalibrationError as exc:
        raise CliError(str(exc)) from None
    image = cv2.imread(str(input_file(args.image, "image")), cv2.IMREAD_COLOR)
    if image is None:
        raise CliError(f"{args.image}: not a readable image (corrupt, or not an image format)")
    if image.shape[:2] != (intr.height, intr.width):
        raise CliError(f"{args.image}: {image.shape[1]}x{image.shape[0]} does not match the intrinsics' "
                       f"{intr.width}x{intr.height}")
    try:
        ext = calibrate_extrinsics(image, intr)
    except CalibrationError as exc:
        raise CliError(f"{args.image}: {exc}") from None
    found = ", ".join(f"{i} ({e:.2f} px)" for i, e in (ext.marker_rms_px or {}).items())
    missing = f"; not detected: {ext.markers_missing}" if ext.markers_missing else ""
    if ext.rms_px > args.max_rms_px:
        raise CliError(f"{args.image}: reprojection RMS {ext.rms_px:.2f} px is over --max-rms-px {args.max_rms_px}: "
                       f"the intrinsics (focal length fx {intr.K[0, 0]:.1f} px?) or the markers do not fit the "
                       f"board (markers used: {found}{missing}); no pose written")
    result = {"T_world_cam": ext.T_world_cam.tolist(), "markers": ext.markers_used, "rms_px": ext.rms_px,
              "marker_rms_px": {str(k): v for k, v in (ext.marker_rms_px or {}).items()},
              "markers_missing": ext.markers_missing}
    if out is not None:
        from spikepingpong.runtime.runs import atomic_write_json

        atomic_write_json(make_parent(out), result)
    if args.json:
        print(json.dumps(result))
    else:
        p = ext.T_world_cam[:3, 3]
        print(f"camera at ({p[0]:+.4f}, {p[1]:+.4f}, {p[2]:+.4f}) m in the table frame; reprojection RMS "
              f"{ext.rms_px:.3f} px from markers {found}{missing}" + (f"; wrote {out}" if out else ""))
    return 0


def _calibrate_example(folder: Path) -> int:
    """A rendered image of the board from the simulated camera and its intrinsics file, to try calibrate on."""
    import cv2

    from spikepingpong.runtime.runs import atomic_write_bytes
    from spikepingpong.sim.camera import RgbdCamera

    cam = RgbdCamera()
    board, _ = cam.render(None, static=cam.render_static(markers=True, supersample=3))
    ok, buf = cv2.imencode(".png", board[..., ::-1])
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(folder / "board.png", buf.tobytes())
    K = cam.config.K
    from spikepingpong.perception.calibration import Intrinsics

    Intrinsics(K, np.zeros(5), cam.config.width, cam.config.height).save(folder / "intrinsics.json")
    print(f"wrote {folder / 'board.png'} and {folder / 'intrinsics.json'}; try: spikepingpong calibrate "
          f"{folder / 'board.png'} --intrinsics {folder / 'intrinsics.json'}")
    return 0


def _cmd_train_detector(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from spikepingpong.perception.learned import MODEL_PATH
    from spikepingpong.runtime.runs import make_run_dir
    from spikepingpong.training.detector import train

    if args.out is not None:
        out = output_file(args.out, suffixes=(".pt",))
        if out.resolve() == MODEL_PATH.resolve():
            raise CliError(f"--out {out}: that is the model shipped with the package; write elsewhere and pass "
                           "it with --detector-weights")
        make_parent(out)
    else:  # a trial run never replaces the shipped weights
        out = make_run_dir(output_dir("runs"), "train-detector") / "detector.pt"
    with Progress(transient=True) as prog:
        task = prog.add_task("training the detector (phase 1, then phase 2)",
                             total=args.epochs + args.reweight_epochs)
        result = train(out, n_frames=args.frames, epochs=args.epochs, reweight_epochs=args.reweight_epochs,
                       seed=args.seed, progress=lambda: prog.advance(task))
    print(f"trained on {result['crops']} crops from {args.frames} rendered frames; wrong after phase 1: "
          f"{result['wrong_after_phase1']}, after re-weighting: {result['wrong_after_phase2']}; wrote {out}")
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from spikepingpong.sim.scenarios import make_scenario, scenario_names

    for name in scenario_names():
        print(f"{name:22s} {make_scenario(name).description}")
    return 0


def _shot_options(p: argparse.ArgumentParser) -> None:
    """The options every job that fires shots into a run folder shares."""
    p.add_argument("--shots", type=positive_int, default=50, help="number of shots (default 50)")
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed gives the same session")
    p.add_argument("--out", default="runs", help="folder for run folders (default ./runs)")
    p.add_argument("--scenario", default="launcher-center-v0", help="shot source; see 'spikepingpong scenarios'")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--detector-weights", default=None,
                   help="use the learned ball detector with these weights (default: the classical detector)")


def _add_session_commands(sub) -> None:
    """Jobs that run shots: demo, collect, flights, and the dataset tools."""
    d = sub.add_parser(
        "demo", help="the main job: a simulated session of launcher shots through the full pipeline",
        description="Fire launcher balls at the simulated robot and return them: rendered 60 Hz RGB-D frames, "
                    "the ball detector, 3-D localisation through the ArUco-calibrated camera, the filter and "
                    "the hit prediction, the strike planner and 4 ms EGM commands to the arm, the racket "
                    "contact and the return's landing; the spike camera records every contact and its offset "
                    "is measured from the spikes. Prints the results per target region (the targets A-D are "
                    "aimed at in turn; the stroke from IMPACT by default, see --policy) and writes "
                    "summary.json, pictures and a GIF of one shot to a timestamped run folder.")
    _shot_options(d)
    d.add_argument("--backend", choices=("sim", "sim-egm"), default="sim",
                   help="sim: in process, faster than real time (default); sim-egm: real time, the arm is the "
                        "fake EGM controller over UDP on 127.0.0.1")
    d.add_argument("--predictor", choices=("system1", "physics", "rnn"), default="system1",
                   help="system1: the paper's EMA filter and drag-free Algorithm 1 (default); physics: the EKF "
                        "on (p, v, w) with our physics, spin and bounce friction included; rnn: the EMA filter and "
                        "the paper's RNN-based baseline (a model from 'train rnn')")
    d.add_argument("--system2", default=None, metavar="shipped|none|PATH",
                   help="System 2, the spike-trained hit-point correction: 'shipped' (the model packaged for the "
                        "predictor; the default where one ships), 'none', or a checkpoint from 'train system2'")
    d.add_argument("--policy", default=None,
                   metavar="impact-hindsight-ekf|impact-hindsight|impact|impact-per-region|impact-planner|planner|"
                           "fixed|random|act|dp|...|PATH",
                   help="the stroke: 'impact-hindsight-ekf' (the shipped IMPACT trained on the paper's random "
                        "demonstrations relabelled in hindsight for every region, reading the states of an EKF run "
                        "beside System 1's EMA on the same measurements: the default with System 1), "
                        "'impact-hindsight' (the same on System 1's EMA states), "
                        "'impact' (the same network on the paper's own labels and System 1's states), "
                        "'impact-per-region' (its per-region ablation), 'impact-planner' (IMPACT taught by the "
                        "planner, on the physics predictor's states: the default with it); 'planner' (the "
                        "model-based stroke planner), 'fixed' (15, 60, 0 deg), 'random' (IMPACT's data "
                        "collection), 'act' / 'act-vision' / 'dp' / 'dp-vision' (the paper's baselines) or a "
                        "checkpoint of IMPACT, ACT or Diffusion Policy")
    d.add_argument("--no-spike", action="store_true", help="do not simulate the spike camera (faster)")
    d.add_argument("--camera", choices=("rendered", "model"), default="rendered",
                   help="rendered frames through the detector (default), or the camera model (faster; 'bench "
                        "camera-model')")
    d.add_argument("--record", action="store_true", help="also record every episode as a dataset in the run folder")
    d.add_argument("--no-video", action="store_true",
                   help="skip the MP4 of a few shots (MuJoCo, 1280x720; about 10 s of rendering a shot here); the GIF "
                        "of one shot is written instead")
    d.add_argument("--no-gif", action="store_true", help="skip the GIF of one shot (written when there is no MP4)")
    cluster_options(d)
    d.set_defaults(func=_cmd_demo)

    ds = sub.add_parser("dataset", help="inspect a recorded dataset")
    dsub = ds.add_subparsers(dest="what", metavar="WHAT", required=True)
    di = dsub.add_parser("info", help="its size, features, outcomes and spike labels",
                         description="Summarise a dataset written by 'spikepingpong collect' (or demo --record).")
    di.add_argument("path", help="the dataset folder")
    di.add_argument("--check", action="store_true",
                    help="open every indexed file and count its rows against the episode table (exit 1 on a "
                         "problem)")
    di.add_argument("--json", action="store_true", help="print one JSON object")
    di.set_defaults(func=_cmd_dataset_info)

    fl = sub.add_parser("flights", help="fly shots with no robot: our physics and the paper's model beside the truth",
                        description="Fire balls of a scenario (each with its own randomised physics) with no robot, "
                                    "and compare where they cross the hitting plane: the truth, our physics with "
                                    "nominal parameters, and the paper's drag-free System 1 model.")
    _shot_options(fl)
    fl.set_defaults(func=_cmd_flights)

    co = sub.add_parser(
        "collect", help="record episodes to a dataset (LeRobot v3.0 layout) for System 2 and IMPACT",
        description="Run shots through the full pipeline and record every one: the arm's joints and commands at "
                    "250 Hz, each camera frame's measurement, filter state and prediction, the truth (ball, "
                    "paddle, contact offset in mm, landing point) and the spike camera's window around the "
                    "contact as a .dat file. Appends to an existing dataset. System 2 needs about 1k contact-"
                    "offset labels (--stroke fixed); IMPACT about 2k random-perturbation returns "
                    "(--stroke random).")
    co.add_argument("--episodes", type=positive_int, default=100, help="number of episodes (default 100)")
    co.add_argument("--out", required=True, help="the dataset folder (made if new, appended to if not)")
    co.add_argument("--seed", type=int, default=0,
                    help="session seed (default 0); appending to a dataset continues this seed's shot numbers, so "
                         "no episode is recorded twice")
    co.add_argument("--scenario", default="launcher-center-v0", help="shot source; see 'spikepingpong scenarios'")
    co.add_argument("--backend", choices=("sim", "sim-egm"), default="sim", help="as for demo (default sim)")
    co.add_argument("--camera", choices=("rendered", "model"), default="rendered",
                    help="rendered: 60 Hz RGB-D frames through the detector (default); model: the camera model's "
                         "measurements, fitted on the rendered pipeline, without rendering (see 'bench "
                         "camera-model' for how close they are)")
    co.add_argument("--predictor", choices=("system1", "physics", "rnn"), default="system1", help="as for demo")
    co.add_argument("--stroke", choices=("fixed", "random", "planner"), default="fixed",
                    help="fixed: the default stroke (System 2's data); random: 15+-10, 60+-10, 0+-20 deg (IMPACT's "
                         "demonstrations, the paper's); planner: the model-based planner's strokes (IMPACT's teacher "
                         "variant)")
    co.add_argument("--targets", default="ABCD", help="target regions aimed at in turn (default ABCD)")
    co.add_argument("--system2", default=None, metavar="shipped|none|PATH",
                    help="System 2, the spike-trained hit-point correction: 'shipped' (the model packaged for the "
                         "predictor; the default where one ships), 'none', or a checkpoint from 'train system2'")
    co.add_argument("--no-spike", action="store_true", help="no spike recordings (no System 2 labels)")
    co.add_argument("--spike-trigger", choices=("measured", "predicted"), default="measured",
                    help="where the spike window comes from: 'measured' (default), around the contact the RGB-D "
                         "track shows (saved from the host's ring buffer); 'predicted', centred on the "
                         "controller's prediction before the contact (System 1's is 5-15 ms off: half the "
                         "contacts are missed, and those kept are the well-predicted ones)")
    co.add_argument("--images", action="store_true",
                    help="record the colour image the controller had at every row (JPEG, downscaled; LeRobot's "
                         "'image' feature observation.images.camera): the vision baselines' input. Rendered "
                         "camera only")
    co.add_argument("--image-size", default=None, metavar="WxH",
                    help="the recorded images' size in px (default 160x120: the 640x480 frame downscaled 4x)")
    co.add_argument("--no-progress", action="store_true", help="no progress bar")
    co.add_argument("--detector-weights", default=None,
                    help="use the learned ball detector with these weights (default: the classical detector)")
    cluster_options(co, resume="the dataset's .pending folder")
    co.set_defaults(func=_cmd_collect)


def _add_check_commands(sub) -> None:
    """Checks against real data: validate, predict-eval, calibrate."""
    from spikepingpong import markers as M

    v = sub.add_parser("validate", help="check the physics against recorded real flights")
    vsub = v.add_subparsers(dest="what", metavar="WHAT", required=True)
    vt = vsub.add_parser(
        "trajectories", help="fit each recorded throw's start and compare where it crosses a late plane",
        description="For each throw: fit the initial state (position, velocity and spin, with a spin prior) to the "
                    "first 0.15 s through the physics, fly it on through the bounce, and report the error where the "
                    "measured ball crosses the plane 0.2 m before its last sample: ours beside the paper's drag-free "
                    "model; also by fit window (0.15, 0.25, 0.35 s) and by spin method.")
    vt.add_argument("path", help="HDF5 (MPI ball_prediction layout, originals/<n>/) or CSV with t,x,y,z")
    vt.add_argument("--json", action="store_true", help="print one JSON object (keys ours, paper_system1)")
    vt.add_argument("--frame", choices=("world", "mpi"), default=None,
                    help="the file's frame (default: mpi for HDF5, world for CSV)")
    vt.add_argument("--table-z", type=float, default=None,
                    help="table surface height in the file's frame for --frame mpi (default 0.739 m)")
    vt.add_argument("--spin", choices=("prior", "generic", "none", "free"), default="prior",
                    help="how each throw's spin is fitted: 'prior' (default) with the spin prior the parameter set "
                         "identified for the throw's launcher settings, or the generic prior of real spins (DeepMind "
                         "states) when it has none; 'generic' always the generic prior; 'none' no spin; 'free' no "
                         "prior (least squares alone)")
    vt.add_argument("--fit-spin", action="store_true", help=argparse.SUPPRESS)  # the older name of --spin free
    vt.add_argument("--params", default="default",
                    help="parameter set: a name (default, literature, paper-system1, a shipped identified set) or a "
                         "JSON file written by 'identify physics --out'")
    vt.add_argument("--held-out", action="store_true",
                    help="score only the throws the parameter set held out of its identification")
    vt.add_argument("--plot", default=None, metavar="DIR",
                    help="also draw measured vs fitted vs predicted for a few throws, before and after the bounce")
    vt.set_defaults(func=_cmd_validate_trajectories)

    pe = sub.add_parser(
        "predict-eval", help="System 1 against the physics predictor on a recorded trajectory file",
        description="Subsample each recorded throw to 60 Hz with 4 mm noise, and compare where System 1 (EMA + "
                    "drag-free Algorithm 1) and the physics predictor (EKF + full physics) say it crosses the "
                    "plane 0.2 m before its last sample, 300, 200 and 100 ms ahead.")
    pe.add_argument("path", help="HDF5 (MPI layout) or CSV with t,x,y,z")
    pe.add_argument("--json", action="store_true", help="one JSON object with keys system1 and physics")
    pe.add_argument("--frame", choices=("world", "mpi"), default=None, help="the file's frame")
    pe.add_argument("--seed", type=int, default=0, help="seed of the measurement noise")
    pe.add_argument("--params", default="default",
                    help="the physics predictor's parameter set: a name or a JSON file (default: default)")
    pe.add_argument("--held-out", action="store_true",
                    help="score only the throws the parameter set held out of its identification")
    pe.set_defaults(func=_cmd_predict_eval)

    cal = sub.add_parser("calibrate", help="the camera's pose in the table frame from an image of the ArUco board",
                         description="Find the board's ArUco markers and solve the camera's pose T_world_cam "
                                     f"with solvePnP. The board: {len(M.MARKERS)} {M.DICTIONARY} markers, "
                                     f"{M.MARKER_SIZE:.2f} m squares lying on the table surface on the robot's "
                                     "half, their centres (x, y) in the table frame (m): "
                                     + ", ".join(f"id {i} ({x:+.2f}, {y:+.2f})" for i, (x, y) in M.MARKERS.items())
                                     + ". Reports each marker's reprojection error, "
                                     "names those not detected, and refuses a pose over --max-rms-px. "
                                     "'--example OUT' writes a rendered board image and its intrinsics to try.")
    cal.add_argument("image", nargs="?", help="a colour image of the table with the board")
    cal.add_argument("--intrinsics", default=None, help="JSON with fx, fy, cx, cy, width, height (and dist)")
    cal.add_argument("--out", default=None, help="write the pose to this JSON file")
    cal.add_argument("--max-rms-px", type=positive_float, default=1.0,
                     help="refuse a pose whose reprojection RMS is over this (default 1 px; a right calibration "
                          "of the rendered board gives 0.45 px, a focal length off by 30 %% gives 1.9 px)")
    cal.add_argument("--example", default=None, metavar="OUT",
                     help="write a rendered board image and its intrinsics file to the folder OUT, to try it on")
    cal.add_argument("--json", action="store_true", help="print the pose as JSON")
    cal.set_defaults(func=_cmd_calibrate)


def _add_bench_command(sub) -> None:
    """The benchmarks."""
    from spikepingpong.bench import BENCHMARKS

    b = sub.add_parser("bench", help="run a benchmark and print ours beside the reference or target",
                       description="Benchmarks: " + "; ".join(f"{k}: {v}" for k, v in BENCHMARKS.items())
                                   + ". 'all' runs every one.")
    b.add_argument("name", help="benchmark name, or 'all'")
    b.add_argument("--json", action="store_true", help="print the figures as JSON")
    b.add_argument("--contacts", type=positive_int, default=500,
                   help="spike: simulated contacts for the measurement accuracy (default 500, ~10 min)")
    b.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                   help="policies: where ACT and Diffusion Policy run (cuda: the first GPU, named in the output; "
                        "the numpy/numba methods stay on one CPU core)")
    b.set_defaults(func=_cmd_bench)


def _add_egm_commands(sub) -> None:
    """The EGM tools: the fake controller and the PC's side."""
    e = sub.add_parser("egm", help="ABB Externally Guided Motion tools")
    esub = e.add_subparsers(dest="what", metavar="WHAT", required=True)
    fr = esub.add_parser(
        "fake-robot", help="play the robot controller's side of EGM on loopback",
        description="A fake IRB 120 controller: sends an EgmRobot every 4 ms to the PC's EGM port, runs the "
                    "servo model on the EgmSensor replies, and can delay, drop and reorder packets. It stops "
                    "by itself after --duration seconds.")
    fr.add_argument("--port", type=port, default=6510, help="the PC's EGM port to send to (default 6510)")
    fr.add_argument("--host", type=host, default="127.0.0.1", help="the PC's address (default 127.0.0.1)")
    fr.add_argument("--duration", type=positive_float, default=10.0, help="seconds to run (default 10)")
    fr.add_argument("--delay-ms", type=float, default=0.0, help="one-way network delay in ms (default 0)")
    fr.add_argument("--loss", type=float, default=0.0, help="probability of dropping a packet (default 0)")
    fr.add_argument("--reorder", type=float, default=0.0, help="probability of swapping two packets (default 0)")
    fr.add_argument("--seed", type=int, default=0, help="seed of the loss and reorder draws")
    fr.set_defaults(func=_cmd_egm_fake_robot)
    eh = esub.add_parser(
        "hold", help="the PC's side: hold the robot where it stands, through the safety gate",
        description="Bind the PC's EGM port, wait for the robot's first packet, and answer every packet with the "
                    "robot's own pose through the safety gate for --duration seconds; prints what the endpoint "
                    "saw, faults included. Pair it with 'egm fake-robot' to rehearse. The endpoint serves one "
                    "robot: --robot-host (and --robot-port), or else the first one it hears. EGM is "
                    "unauthenticated UDP: run it on a network only the PC and the controller share.")
    eh.add_argument("--port", type=port, default=6510, help="the PC's EGM port (default 6510)")
    eh.add_argument("--host", type=host, default="127.0.0.1",
                    help="the PC's address to bind (default 127.0.0.1; the PC's address on the robot network for "
                         "a real controller)")
    eh.add_argument("--robot-host", type=host, default=None,
                    help="the controller's address: datagrams from any other are "
                                                       "ignored (default: the first peer heard)")
    eh.add_argument("--robot-port", type=port, default=None, help="the controller's source port (default: any)")
    eh.add_argument("--duration", type=positive_float, default=10.0, help="seconds to hold (default 10)")
    eh.add_argument("--connect-timeout", type=positive_float, default=5.0,
                    help="seconds to wait for the robot (default 5)")
    eh.set_defaults(func=_cmd_egm_hold)


def _add_spike_commands(sub) -> None:
    """The spike-camera tools."""
    sp = sub.add_parser("spike", help="spike-camera recordings: info, view, reconstruct, measure, simulate")
    ssub = sp.add_subparsers(dest="action", metavar="ACTION", required=True)
    for action, text in (("info", "frames, layout, duration and the mean spike rate"),
                         ("view", "write TFP frames (PNG, optionally a GIF) of a window"),
                         ("reconstruct", "one TFP or TFI image, with its PSNR against a ground truth"),
                         ("measure", "the contact offset (mm, paddle coordinates) with its frame and confidence")):
        a = ssub.add_parser(action, help=text, description=text[0].upper() + text[1:] + ".")
        a.add_argument("file", help="a spike .dat file")
        a.add_argument("--height", type=positive_int, default=None,
                       help="frame height in pixels (default: from FILE.json, as collect and simulate-contact write)")
        a.add_argument("--width", type=positive_int, default=None,
                       help="frame width in pixels (default: from FILE.json)")
        a.add_argument("--layout", choices=("auto", "standard", "raw1000"), default="auto",
                       help="standard (H*W/8 bytes a frame) or raw1000 (12 header bits per half-row)")
        a.add_argument("--rate", type=positive_float, default=None,
                       help="readout rate in Hz (default: from FILE.json, else 20000)")
        a.add_argument("--allow-partial", action="store_true",
                       help="read a file whose size is not a whole number of frames (a cut-off recording)")
        if action in ("view", "reconstruct"):
            a.add_argument("--tick", type=int, default=None, help="the centre tick (default: the middle)")
            a.add_argument("--half", type=nonnegative_int, default=20, help="TFP half-window in ticks (default 20)")
            a.add_argument("--out", required=True,
                           help="output folder (view) or image file (reconstruct: .png, .jpg, .bmp or .tif)")
        if action == "view":
            a.add_argument("--count", type=positive_int, default=20, help="frames to write (default 20)")
            a.add_argument("--gif", action="store_true", help="also write window.gif")
        if action == "reconstruct":
            a.add_argument("--method", choices=("tfp", "tfi"), default="tfp")
            a.add_argument("--truth", default=None, help="a ground-truth grey PNG: print the PSNR")
        if action == "measure":
            a.add_argument("--f-px", type=positive_float, default=None,
                           help="focal length in pixels (default: from FILE.json)")
            a.add_argument("--cx", type=float, default=None, help="principal point u (default: from FILE.json)")
            a.add_argument("--cy", type=float, default=None, help="principal point v (default: from FILE.json)")
            a.add_argument("--mono", action="store_true", help="a monochrome sensor (default: Bayer bggr)")
            a.add_argument("--json", action="store_true", help="print one JSON object")
        a.set_defaults(func=_cmd_spike)
    sim = ssub.add_parser("simulate-contact", help="write a simulated contact recording and its truth",
                          description="Simulate one random ball-paddle contact seen by a Bayer spike camera; "
                                      "write FILE.dat and FILE.json (intrinsics and the true offset).")
    sim.add_argument("--out", required=True, help="the .dat file to write")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--preset", choices=("ideal", "noisy"), default="noisy")
    sim.set_defaults(func=_cmd_spike_simulate)


def _add_model_commands(sub) -> None:
    """Training and the scenario registry."""
    tr = sub.add_parser("train", help="train a learned model")
    trsub = tr.add_subparsers(dest="what", metavar="WHAT", required=True)
    td = trsub.add_parser("detector", help="the learned ball detector, on rendered frames",
                          description="Render frames with the simulated camera, crop them around the ball (and "
                                      "empty crops), train the heatmap network, re-weight the crops it got wrong and "
                                      "train again (the paper's two-phase recipe); write the weights atomically.")
    td.add_argument("--frames", type=positive_int, default=3000, help="rendered frames with a ball (default 3000)")
    td.add_argument("--epochs", type=positive_int, default=14, help="phase-1 epochs (default 14)")
    td.add_argument("--reweight-epochs", type=nonnegative_int, default=5, help="phase-2 epochs (default 5)")
    td.add_argument("--seed", type=int, default=100, help="training seed (default 100)")
    td.add_argument("--out", default=None,
                    help="weights file (default: detector.pt in a new run folder under ./runs; the model shipped "
                         "in the package is never replaced by a trial run)")
    td.set_defaults(func=_cmd_train_detector)
    add_train_system2(trsub)
    add_train_rnn(trsub)
    add_train_impact(trsub)
    add_train_baselines(trsub)
    add_train_camera_model(trsub)

    s = sub.add_parser("scenarios", help="list the registered scenarios")
    s.set_defaults(func=_cmd_scenarios)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="spikepingpong",
        description="SpikePingpong: robot table tennis after the SpikePingpong paper (ICLR 2026), "
                    "with a faithful simulator as the default backend.")
    p.add_argument("--version", action="version", version=f"spikepingpong {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    _add_session_commands(sub)
    _add_check_commands(sub)
    add_identify_command(sub)
    add_cameras_command(sub)
    add_eval_commands(sub)
    _add_bench_command(sub)
    _add_egm_commands(sub)
    _add_spike_commands(sub)
    _add_model_commands(sub)
    add_reproduce_command(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse said why (usage and one error line) or printed --help
        return exc.code if isinstance(exc.code, int) else 2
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
    except OSError as exc:  # a path the checks could not foresee (a disk that filled, a file that vanished)
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"spikepingpong: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("spikepingpong: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
