"""What a new user's ordinary mistakes do to the CLI: nothing is lost, nothing is silent.

Every path mistake (a file where a folder belongs, a folder where a file belongs, a read-only folder, a
missing input) is one line on stderr, exit status 2, and nothing written. The data-loss cases of a
dataset (a half-written folder, a repeated seed, a truncated file) are refused or handled.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from spikepingpong.cli import main


def _tree(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): (p.stat().st_size if p.is_file() else -1) for p in sorted(root.rglob("*"))}


def _read_only(folder: Path) -> bool:
    """Make `folder` unwritable for real (as root, permission bits do not stop writes; chattr +i does)."""
    folder.chmod(0o555)
    probe = folder / ".probe"
    try:
        probe.write_bytes(b"")
    except OSError:
        return True
    probe.unlink()
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode == 0:
        return True
    return False


def _writable_again(folder: Path) -> None:
    if shutil.which("chattr"):
        subprocess.run(["chattr", "-i", str(folder)], capture_output=True)
    folder.chmod(0o755)


@pytest.fixture
def place(tmp_path):
    (tmp_path / "afile.txt").write_text("not a folder\n")
    (tmp_path / "adir").mkdir()
    ro = tmp_path / "readonly"
    ro.mkdir()
    ok = _read_only(ro)
    yield tmp_path, ok
    _writable_again(ro)


# (argv with {file}, {dir}, {ro}, {missing} placeholders, what the case is)
SWEEP = [
    (["demo", "--shots", "1", "--out", "{file}"], "file for a folder"),
    (["demo", "--shots", "1", "--out", "{ro}/runs"], "read-only folder"),
    (["flights", "--shots", "1", "--out", "{file}"], "file for a folder"),
    (["flights", "--shots", "1", "--out", "{ro}"], "read-only folder"),
    (["collect", "--episodes", "1", "--out", "{file}"], "file for a folder"),
    (["collect", "--episodes", "1", "--out", "{ro}/ds"], "read-only folder"),
    (["dataset", "info", "{file}"], "file for a folder"),
    (["dataset", "info", "{missing}/ds"], "missing"),
    (["validate", "trajectories", "{dir}"], "folder for a file"),
    (["validate", "trajectories", "{missing}/x.csv"], "missing"),
    (["predict-eval", "{dir}"], "folder for a file"),
    (["calibrate", "{dir}", "--intrinsics", "{file}"], "folder for a file"),
    (["calibrate", "{file}", "--intrinsics", "{missing}/i.json"], "missing"),
    (["calibrate", "{file}", "--intrinsics", "{file}", "--out", "{dir}"], "folder for a file"),
    (["calibrate", "--example", "{file}"], "file for a folder"),
    (["calibrate", "--example", "{ro}/ex"], "read-only folder"),
    (["spike", "info", "{dir}", "--height", "8", "--width", "8"], "folder for a file"),
    (["spike", "info", "{missing}/x.dat", "--height", "8", "--width", "8"], "missing"),
    (["spike", "view", "{missing}/x.dat", "--height", "8", "--width", "8", "--out", "{dir}/v"], "missing"),
    (["spike", "view", "{file}", "--height", "8", "--width", "8", "--out", "{file}"], "file for a folder"),
    (["spike", "view", "{file}", "--height", "8", "--width", "8", "--out", "{ro}/v"], "read-only folder"),
    (["spike", "reconstruct", "{file}", "--height", "8", "--width", "8", "--out", "{dir}"], "folder for a file"),
    (["spike", "reconstruct", "{file}", "--height", "8", "--width", "8", "--out", "{ro}/r.png"], "read-only folder"),
    (["spike", "measure", "{dir}", "--height", "8", "--width", "8"], "folder for a file"),
    (["spike", "simulate-contact", "--out", "{dir}"], "folder for a file"),
    (["spike", "simulate-contact", "--out", "{ro}/c.dat"], "read-only folder"),
    (["train", "detector", "--frames", "1", "--out", "{dir}"], "folder for a file"),
    (["train", "detector", "--frames", "1", "--out", "{ro}/d.pt"], "read-only folder"),
]


@pytest.mark.parametrize("argv,case", SWEEP, ids=[" ".join(a[:2]) + f" ({c})" for a, c in SWEEP])
def test_every_path_mistake_is_one_line_exit_2_and_writes_nothing(place, capsys, argv, case):
    root, read_only_works = place
    if case == "read-only folder" and not read_only_works:
        pytest.skip("this machine cannot make a folder read-only for this user")
    sub = {"{file}": str(root / "afile.txt"), "{dir}": str(root / "adir"), "{ro}": str(root / "readonly"),
           "{missing}": str(root / "no" / "such")}
    args = []
    for a in argv:
        for k, v in sub.items():
            a = a.replace(k, v)
        args.append(a)
    before = _tree(root)
    capsys.readouterr()
    rc = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, (args, err)
    assert len(err) == 1 and err[0].startswith("spikepingpong: error: "), err
    assert _tree(root) == before, "something was written"


def test_a_png_named_csv_and_a_folder_are_named_in_the_error(tmp_path, capsys):
    import cv2
    import numpy as np

    png = tmp_path / "throws.csv"
    png.write_bytes(cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes())
    assert main(["validate", "trajectories", str(png)]) == 2
    assert main(["validate", "trajectories", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{png}: not a text CSV file" in err and f"{tmp_path}: is a folder" in err


def test_a_csv_in_the_wrong_frame_says_why_and_fails(tmp_path, capsys):
    """Real MPI throws written as a CSV in MPI's frame, read without --frame mpi: no NaN table."""
    import numpy as np

    t = np.arange(0, 0.6, 0.01)
    rows = ["t,x,y,z"] + [f"{a:.3f},{0.2 + 5 * a:.4f},{0.1:.4f},{1.0 + 2 * a - 4.9 * a * a:.4f}" for a in t]
    csv = tmp_path / "mpi_frame.csv"
    csv.write_text("\n".join(rows) + "\n")
    assert main(["validate", "trajectories", str(csv), "--json"]) == 2
    err = capsys.readouterr().err
    assert "--frame mpi" in err and "never travel towards the robot" in err
    assert main(["predict-eval", str(csv)]) == 2
    assert "--frame mpi" in capsys.readouterr().err


def test_calibrate_refuses_a_wrong_focal_length_and_names_the_markers(tmp_path, capsys):
    import json

    ex = tmp_path / "ex"
    assert main(["calibrate", "--example", str(ex)]) == 0
    capsys.readouterr()
    assert main(["calibrate", str(ex / "board.png"), "--intrinsics", str(ex / "intrinsics.json"), "--json"]) == 0
    good = json.loads(capsys.readouterr().out)
    assert good["rms_px"] < 1.0 and good["markers"] == [0, 1, 2, 3, 4] and not good["markers_missing"]
    intr = json.loads((ex / "intrinsics.json").read_text())
    intr["fx"] = intr["fy"] = 500.0  # the mistake: 500 px instead of 385
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(intr))
    out = tmp_path / "pose.json"
    assert main(["calibrate", str(ex / "board.png"), "--intrinsics", str(wrong), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "reprojection RMS" in err and "focal length" in err and not out.exists()


def test_egm_bad_host_and_port_are_one_line(capsys):
    for argv in (["egm", "fake-robot", "--host", "not.a.host.invalid", "--duration", "0.1"],
                 ["egm", "fake-robot", "--port", "70000"], ["egm", "fake-robot", "--duration", "-1"]):
        assert main(argv) == 2
        assert "error: argument" in capsys.readouterr().err


# -- the data-loss cases -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_episodes(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "ds"
    assert main(["collect", "--episodes", "2", "--out", str(root), "--no-spike", "--no-progress"]) == 0
    return root


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


@pytest.mark.slow
def test_collect_refuses_a_half_written_dataset(two_episodes, tmp_path, capsys):
    ds = _copy(two_episodes, tmp_path / "half")
    (ds / "meta" / "info.json").unlink()
    before = _tree(ds)
    assert main(["collect", "--episodes", "1", "--out", str(ds), "--no-spike", "--no-progress"]) == 2
    assert "not a complete dataset" in capsys.readouterr().err
    assert _tree(ds) == before


@pytest.mark.slow
def test_appending_continues_the_seed_and_never_records_an_episode_twice(two_episodes, tmp_path):
    import json

    from spikepingpong.data.dataset import EpisodeDataset

    ds = _copy(two_episodes, tmp_path / "more")
    assert main(["collect", "--episodes", "1", "--out", str(ds), "--no-spike", "--no-progress"]) == 0
    rows = EpisodeDataset(ds).episode_rows()
    assert [r["shot"] for r in rows] == [0, 1, 2]
    launches = {json.dumps(json.loads(r["truth"])["launch_v"]) for r in rows}
    assert len(launches) == 3  # three different shots, no copy of episode 0


@pytest.mark.slow
def test_a_truncated_data_file_is_found_and_refuses_an_append(two_episodes, tmp_path, capsys):
    ds = _copy(two_episodes, tmp_path / "cut")
    data = ds / "data" / "chunk-000" / "file-001.parquet"
    data.write_bytes(data.read_bytes()[:1000])
    assert main(["dataset", "info", str(ds), "--check"]) == 1
    out = capsys.readouterr()
    assert "file-001.parquet does not open" in out.err and "1 problem(s)" in out.out
    before = _tree(ds)
    assert main(["collect", "--episodes", "1", "--out", str(ds), "--no-spike", "--no-progress"]) == 2
    assert "refusing to append" in capsys.readouterr().err and _tree(ds) == before
    assert main(["dataset", "info", str(two_episodes), "--check"]) == 0


def test_train_detector_never_replaces_the_shipped_weights(tmp_path, monkeypatch, capsys):
    import spikepingpong.training.detector as training
    from spikepingpong.perception.learned import MODEL_PATH

    seen = []

    def fake_train(out, **kw):
        seen.append(Path(out))
        return {"crops": 0, "wrong_after_phase1": 0, "wrong_after_phase2": 0}

    monkeypatch.setattr(training, "train", fake_train)
    monkeypatch.chdir(tmp_path)
    assert main(["train", "detector", "--frames", "1"]) == 0
    assert seen[-1].resolve() != MODEL_PATH.resolve() and seen[-1].name == "detector.pt"
    assert seen[-1].resolve().is_relative_to((tmp_path / "runs").resolve())
    assert main(["train", "detector", "--frames", "1", "--out", str(MODEL_PATH)]) == 2
    assert "shipped with the package" in capsys.readouterr().err and len(seen) == 1


def test_an_interrupted_demo_leaves_no_empty_run_folder(tmp_path, monkeypatch):
    import spikepingpong.runtime.demo as demo

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "run_session", interrupted)
    with pytest.raises(KeyboardInterrupt):
        demo.run_demo(shots=1, out=tmp_path / "runs", progress=False)
    assert list((tmp_path / "runs").iterdir()) == []


def test_cli_module_runs_as_a_script_with_a_one_line_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "spikepingpong", "dataset", "info", str(tmp_path / "nope")],
                       capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no such dataset folder" in r.stderr


@pytest.mark.slow
def test_missed_real_time_deadlines_are_said_plainly(tmp_path, capsys):
    import dataclasses

    from spikepingpong.runtime.demo import print_demo, run_demo

    res = run_demo(shots=1, out=tmp_path, spike=False, gif=False, progress=False)
    capsys.readouterr()
    print_demo(res)
    assert "deadlines" not in capsys.readouterr().out  # the sim backend keeps no real time: nothing to miss
    s = dict(res.summary, backend="sim-egm", timing=dict(res.summary["timing"], late_ticks=900, cycle_overruns=40))
    print_demo(dataclasses.replace(res, summary=s))
    out = capsys.readouterr().out
    assert "real-time deadlines missed" in out and "do not stand for the robot" in out and "900" in out
