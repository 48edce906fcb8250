"""`spikepingpong eval`: targets in turn or the paper's sequence, Wilson intervals, determinism for a seed,
and the command's JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spikepingpong.runtime.evaluate import EvalConfig, evaluate, targets_for, wilson


def test_the_sequence_holds_25_of_each_region_per_100_shots_in_a_seeded_order():
    seq = targets_for(200, 5, sequence=True)
    for block in (seq[:100], seq[100:]):
        assert sorted(set(block)) == ["A", "B", "C", "D"] and all(block.count(t) == 25 for t in "ABCD")
    assert seq == targets_for(200, 5, True) and seq != targets_for(200, 6, True)
    assert targets_for(6, 0, False) == "ABCDAB"


def test_wilson_interval_closed_forms():
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(3.8415 / (10 + 3.8415), abs=1e-4)  # z^2 / (n + z^2)
    lo, hi = wilson(5, 10)
    assert lo + hi == pytest.approx(1.0) and 0.2 < lo < 0.25
    assert wilson(0, 0) is None


def test_eval_is_deterministic_for_a_seed_and_reports_the_issue_keys():
    cfg = EvalConfig(policy="planner", predictor="physics", shots=3, seed=8123)
    a, b = evaluate(cfg), evaluate(cfg)
    for s in (a, b):
        s.pop("_session")
        s.pop("wall_time_s")
        s.pop("timing")
    assert json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)
    for k in ("hit_rate", "return_rate", "success_30cm", "success_20cm", "success_10cm", "contact_mae_mm",
              "by_target", "failures", "landing_distance_m", "intervals_95"):
        assert k in a
    assert set(a["by_target"]) == {"A", "B", "C"}
    assert a["policy"] == "planner" and a["paper"]["impact"]["success_30cm"] == 0.92


def test_eval_cli_json_and_refusals(tmp_path, capsys):
    from spikepingpong.cli import main

    assert main(["eval", "--shots", "1", "--seed", "8124", "--policy", "fixed", "--json", "--out",
                 str(tmp_path / "ev")]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["shots"] == 1 and s["policy"] == "fixed"
    assert (tmp_path / "ev" / "summary.json").is_file() and (tmp_path / "ev" / "landings.png").is_file()
    assert main(["eval", "--policy", str(tmp_path / "missing.npz"), "--shots", "1"]) == 2
    assert "missing.npz" in capsys.readouterr().err
    assert main(["eval", "--shots", "0"]) == 2
    assert main(["eval", "--shots", "1", "--follow-through", "0.5"]) == 2  # beyond 0.2 s
    assert "follow_through" in capsys.readouterr().err
    assert main(["eval", "--follow-through", "0.04", "contact"]) == 2  # does not apply there
    assert np.isfinite(s["hit_rate"])
