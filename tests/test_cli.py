"""The command line: help for every subcommand, and the main job end to end."""

from __future__ import annotations

import json

import pytest

from spikepingpong.cli import build_parser, main


@pytest.mark.parametrize("argv", [["--help"], ["demo", "--help"], ["validate", "trajectories", "--help"],
                                  ["bench", "--help"], ["scenarios", "--help"]])
def test_help_explains(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_demo_writes_a_run_folder(tmp_path, capsys):
    assert main(["demo", "--shots", "4", "--seed", "3", "--out", str(tmp_path), "--no-progress"]) == 0
    (run,) = tmp_path.iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["shots"] == 4 and summary["seed"] == 3 and len(summary["per_shot"]) == 4
    assert (run / "top_view.png").stat().st_size > 10_000 and (run / "side_view.png").stat().st_size > 10_000
    assert sum(summary["outcomes"].values()) == 4
    e = summary["hitting_plane_error_mm"]
    if e["ours_nominal"]["n"]:
        assert e["ours_nominal"]["median"] < e["paper_system1"]["median"]
    assert "wrote" in capsys.readouterr().out


def test_demo_is_deterministic(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    main(["demo", "--shots", "3", "--seed", "5", "--out", str(a), "--no-progress"])
    main(["demo", "--shots", "3", "--seed", "5", "--out", str(b), "--no-progress"])
    sa = json.loads(next(a.iterdir()).joinpath("summary.json").read_text())
    sb = json.loads(next(b.iterdir()).joinpath("summary.json").read_text())
    assert sa["per_shot"] == sb["per_shot"]


def test_bad_options_are_one_line_errors(tmp_path, capsys):
    assert main(["demo", "--shots", "0", "--out", str(tmp_path)]) == 2
    assert main(["demo", "--scenario", "nope-v0", "--out", str(tmp_path)]) == 2
    assert main(["bench", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario" in err and "unknown benchmark" in err
