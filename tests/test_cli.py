"""The command line: help for every subcommand, and the main job end to end."""

from __future__ import annotations

import json

import pytest

from spikepingpong.cli import build_parser, main


@pytest.mark.parametrize("argv", [["--help"], ["demo", "--help"], ["validate", "trajectories", "--help"],
                                  ["bench", "--help"], ["scenarios", "--help"], ["flights", "--help"],
                                  ["collect", "--help"]])
def test_help_explains(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 0
    assert "usage:" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_runs_the_pipeline_and_writes_its_run_folder(tmp_path, capsys):
    assert main(["demo", "--shots", "2", "--seed", "0", "--out", str(tmp_path), "--no-progress", "--no-spike"]) == 0
    (run,) = tmp_path.iterdir()
    summary = json.loads((run / "summary.json").read_text())
    for key in ("hit_rate", "return_rate", "contact_mae_mm", "success_30cm", "success_20cm", "success_10cm",
                "failures", "by_target", "timing"):
        assert key in summary
    assert summary["shots"] == 2 and len(summary["per_shot"]) == 2
    assert summary["successes"] + sum(summary["failures"].values()) + summary["serve_faults"] == 2
    for name in ("trajectories.png", "hitting_plane.png", "landings.png", "contact_offsets.png"):
        assert (run / name).stat().st_size > 5_000, name
    # the MP4 where a GL context can be made, else the GIF, and the summary says which
    video = "shots.mp4" if "unavailable" not in summary["video"] else "shot.gif"
    assert (run / video).stat().st_size > 5_000 and video in summary["files"]
    out = capsys.readouterr().out
    assert "wrote" in out and "target" in out


def test_flights_writes_a_run_folder(tmp_path, capsys):
    assert main(["flights", "--shots", "4", "--seed", "3", "--out", str(tmp_path), "--no-progress"]) == 0
    (run,) = tmp_path.iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["shots"] == 4 and summary["seed"] == 3 and len(summary["per_shot"]) == 4
    assert (run / "top_view.png").stat().st_size > 10_000 and (run / "side_view.png").stat().st_size > 10_000
    assert sum(summary["outcomes"].values()) == 4
    e = summary["hitting_plane_error_mm"]
    if e["ours_nominal"]["n"]:
        assert e["ours_nominal"]["median"] < e["paper_system1"]["median"]
    assert "wrote" in capsys.readouterr().out


def test_flights_are_deterministic(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    main(["flights", "--shots", "3", "--seed", "5", "--out", str(a), "--no-progress"])
    main(["flights", "--shots", "3", "--seed", "5", "--out", str(b), "--no-progress"])
    sa = json.loads(next(a.iterdir()).joinpath("summary.json").read_text())
    sb = json.loads(next(b.iterdir()).joinpath("summary.json").read_text())
    assert sa["per_shot"] == sb["per_shot"]


def test_bad_options_are_one_line_errors(tmp_path, capsys):
    assert main(["demo", "--shots", "0", "--out", str(tmp_path)]) == 2
    assert main(["demo", "--scenario", "nope-v0", "--out", str(tmp_path)]) == 2
    assert main(["flights", "--shots", "0", "--out", str(tmp_path)]) == 2
    assert not list(tmp_path.iterdir())  # no run folder for a session that never started
    assert main(["bench", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario" in err and "unknown benchmark" in err


def test_cluster_options_are_checked(tmp_path, capsys):
    ds = str(tmp_path / "ds")
    assert main(["collect", "--episodes", "1", "--out", ds, "--workers", "1", "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert main(["collect", "--episodes", "1", "--out", ds, "--scheduler", "127.0.0.1:8786"]) == 2
    assert main(["collect", "--episodes", "1", "--out", ds, "--resume", "--no-progress"]) == 2
    assert main(["eval", "--shots", "1", "--resume", "--no-progress"]) == 2
    assert main(["eval", "contact", "--shots", "1", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "give one" in err and "tcp://HOST:PORT" in err and "holds no interrupted collect run" in err
    assert "give the --out folder" in err and "unrecognized arguments: --resume" in err
    assert not (tmp_path / "ds" / ".pending").exists()


@pytest.mark.slow
def test_collect_appends_episodes_to_a_dataset(tmp_path, capsys):
    from spikepingpong.data.dataset import EpisodeDataset

    args = ["collect", "--episodes", "2", "--out", str(tmp_path / "ds"), "--no-spike", "--no-progress",
            "--stroke", "random"]
    assert main(args + ["--workers", "2"]) == 0  # a local Dask cluster
    assert main(args[:2] + ["1"] + args[3:] + ["--seed", "1", "--workers", "0"]) == 0  # in this process
    ds = EpisodeDataset(tmp_path / "ds")
    assert len(ds) == 3 and ds.info["total_episodes"] == 3
    strokes = [ds.episode(i)["stroke_deg"] for i in range(3)]
    assert all(s is None or len(s) == 3 for s in strokes)
    assert "recorded 2 episodes" in capsys.readouterr().out
    assert main(["dataset", "info", str(tmp_path / "ds"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 3 and sum(info["outcomes"].values()) == 3 and "observation.state" in info["features"]
    assert main(["dataset", "info", str(tmp_path / "nothing")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
