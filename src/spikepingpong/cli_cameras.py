"""`spikepingpong cameras`: the connected RealSense devices; `cameras record` writes a frames folder from
one; `cameras replay` runs the perception path on a frames folder or a recorded dataset episode."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from spikepingpong.cli_checks import CliError, output_dir


def _cmd_cameras(args: argparse.Namespace) -> int:
    from spikepingpong.cameras.realsense import RealSenseError, list_devices, load_sdk

    try:
        rs = load_sdk()
    except RealSenseError as exc:
        if args.json:
            print(json.dumps({"sdk": False, "devices": [], "error": str(exc)}))
        raise CliError(str(exc)) from None
    devices = list_devices(rs)
    if args.json:
        print(json.dumps({"sdk": True, "sdk_version": getattr(rs, "__version__", None), "devices": devices}))
        return 0
    if not devices:
        print("no RealSense camera is connected (the SDK is installed; check the USB 3 cable and 'lsusb')")
        return 0
    for d in devices:
        print(f"{d['name']}  serial {d['serial']}  firmware {d['firmware']}  USB {d['usb'] or '?'}")
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from spikepingpong.cameras.realsense import RealSenseCamera, RealSenseError
    from spikepingpong.cameras.replay import FrameFolderWriter, ReplayError

    out = output_dir(args.out, "--out")
    if out.exists() and any(out.iterdir()):
        raise CliError(f"--out {out}: not empty; record frames into a new folder")
    if not 0 < args.seconds <= 600:
        raise CliError(f"--seconds: expected 0 < s <= 600, got {args.seconds}")
    try:
        cam = RealSenseCamera(serial=args.serial, fps=args.fps)
    except RealSenseError as exc:
        raise CliError(str(exc)) from None
    try:
        first = None
        end = time.monotonic() + args.seconds
        while first is None and time.monotonic() < end:
            got = cam.read(time.monotonic())
            first = got[0] if got else None
            time.sleep(0.002)
        if first is None:
            raise CliError("the camera sent no frame within --seconds")
        pose = None
        if args.calibrate:
            from spikepingpong.perception.calibration import CalibrationError, calibrate_extrinsics

            try:
                ext = calibrate_extrinsics(first.bgr, cam.intrinsics())
            except CalibrationError as exc:
                raise CliError(f"--calibrate: the ArUco board in the first frame: {exc}") from None
            pose = ext.T_world_cam
            print(f"camera pose from the board: reprojection RMS {ext.rms_px:.2f} px", file=sys.stderr)
        n = 0
        with FrameFolderWriter(out, cam.K, cam.width, cam.height, cam.dist, T_world_cam=pose,
                               source=f"RealSense {args.serial or ''}".strip()) as w:
            w.add(first)
            n = 1
            while time.monotonic() < end:
                for f in cam.read(time.monotonic()):
                    w.add(f)
                    n += 1
                time.sleep(0.001)
    except ReplayError as exc:
        raise CliError(str(exc)) from None
    finally:
        cam.close()
    lost = f"; the camera numbered {cam.dropped} more that never arrived" if cam.dropped else ""
    print(f"recorded {n} frames to {out}{lost}")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from spikepingpong.cameras.replay import ReplayCamera, ReplayError, replay_perception
    from spikepingpong.cli_checks import input_file
    from spikepingpong.data.dataset import DatasetError

    src = Path(args.source)
    T = None
    if args.pose is not None:
        try:
            T = np.asarray(json.loads(input_file(args.pose, "pose file").read_text())["T_world_cam"], float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError(f"T_world_cam is {T.shape}, not a finite 4x4")
        except (KeyError, ValueError, TypeError) as exc:  # JSONDecodeError is a ValueError
            raise CliError(f"--pose {args.pose}: expected the JSON 'spikepingpong calibrate --out' writes "
                           f"({exc})") from None
    try:
        if (src / "camera.json").exists():
            cam = ReplayCamera.from_folder(src)
        elif (src / "meta" / "info.json").exists():
            cam = ReplayCamera.from_dataset(src, args.episode)
        else:
            raise CliError(f"{src}: neither a frames folder (camera.json) nor a dataset (meta/info.json)")
        records = replay_perception(cam, T, predictor=args.predictor)
    except (ReplayError, DatasetError, IndexError) as exc:
        raise CliError(str(exc)) from None
    det = sum(r.detection is not None for r in records)
    acc = sum(r.accepted for r in records)
    preds = [r.prediction for r in records if r.prediction is not None and r.prediction.hittable]
    last = preds[-1] if preds else None
    summary = {"frames": len(records), "detected": det, "accepted": acc, "hittable_predictions": len(preds),
               "hit_point": None if last is None else np.asarray(last.point).tolist(),
               "hit_time": None if last is None else float(last.time),
               "track": [{"t": r.t_exposure, "p": np.asarray(r.p_filt).tolist()} for r in records
                         if r.p_filt is not None] if args.track else None}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{len(records)} frames: ball detected in {det}, {acc} filtered states, {len(preds)} hittable predictions")
    if last is not None:
        p = last.point
        print(f"last predicted hit point ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m at t = {last.time:.3f} s")
    return 0


def add_cameras_command(sub) -> None:
    c = sub.add_parser("cameras", help="the connected RealSense cameras; record and replay RGB-D frames",
                       description="Lists the connected RealSense cameras (or says that none is, or that the SDK "
                                   "is missing). 'record' writes a frames folder from one; 'replay' runs the "
                                   "perception path (detector, depth, 3-D point, filter, hit predictor) on a "
                                   "frames folder or on a dataset episode's measurements, without a device.")
    c.add_argument("--json", action="store_true", help="the list as JSON")
    c.set_defaults(func=_cmd_cameras)
    cs = c.add_subparsers(dest="cameras_cmd")
    r = cs.add_parser("record", help="record colour and aligned depth from a RealSense into a frames folder")
    r.add_argument("--out", required=True, help="a new folder for the frames")
    r.add_argument("--seconds", type=float, default=5.0, help="how long to record (default 5)")
    r.add_argument("--serial", default=None, help="the device's serial number (default: the only one connected)")
    r.add_argument("--fps", type=int, default=60, choices=(15, 30, 60, 90), help="frame rate (default 60)")
    r.add_argument("--calibrate", action="store_true",
                   help="measure the camera's pose on the ArUco board in the first frame and store it")
    r.set_defaults(func=_cmd_record)
    p = cs.add_parser("replay", help="run the perception path on recorded frames")
    p.add_argument("source", help="a frames folder, or a dataset folder written by 'collect'")
    p.add_argument("--episode", type=int, default=0, help="the dataset's episode (default 0)")
    p.add_argument("--pose", default=None,
                   help="the camera's pose (JSON from 'spikepingpong calibrate --out'), if the recording has none")
    p.add_argument("--predictor", choices=("system1", "physics"), default="system1", help="the hit predictor")
    p.add_argument("--track", action="store_true", help="include the filtered track in --json")
    p.add_argument("--json", action="store_true", help="the summary as JSON")
    p.set_defaults(func=_cmd_replay)
