"""`validate trajectories`: the physics on real flights, and bad input handled cleanly."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import need_data
from spikepingpong.cli import main
from spikepingpong.eval import TrajectoryError, load_throws, to_world, validate
from spikepingpong.physics import DEFAULT, BallState, simulate

MPI = ("mpi_ball_trajectories",)


@pytest.mark.parametrize("name", ["no_spin_robot_simple.hdf5", "mn5008_no_spin.hdf5"])
def test_our_physics_beats_the_drag_free_model_on_real_throws(name):
    throws, errors = load_throws(need_data(*MPI, name))
    assert not errors and len(throws) >= 10
    result = validate(throws)
    ours, paper = result["ours"], result["paper_system1"]
    assert ours["n"] == paper["n"] == len(throws)
    # a wide margin: measured 3.8x (48 throws) and 2.5x (10 throws) on the median
    assert ours["median_mm"] * 2.2 < paper["median_mm"]
    assert ours["p90_mm"] * 2.0 < paper["p90_mm"]
    assert ours["median_mm"] < 80.0
    assert ours["fit_rms_mm"] < 3.0  # the first 0.15 s are fitted to the measurement noise


def _write_csv(path, t, p, throw_col=False):
    with open(path, "w") as fh:
        fh.write("t,x,y,z" + (",throw" if throw_col else "") + "\n")
        for ti, pi in zip(t, p, strict=True):
            fh.write(f"{ti:.6f},{pi[0]:.6f},{pi[1]:.6f},{pi[2]:.6f}" + (",a" if throw_col else "") + "\n")


def _simulated_throw(seed=0):
    rng = np.random.default_rng(seed)
    state = BallState([[0.05, 1.2, 0.3]], [[0.2, -5.0 + rng.normal(0, 0.1), 1.0]], [[0.0, 0.0, 0.0]])
    r = simulate(state, DEFAULT, 0.75, record_every=1)
    keep = np.arange(0, r.times.size, 5)  # 200 Hz
    return r.times[keep], r.positions[keep, 0]


def test_a_throw_flown_by_our_physics_is_recovered_exactly(tmp_path):
    t, p = _simulated_throw()
    csv = tmp_path / "throw.csv"
    _write_csv(csv, t, p)
    throws, errors = load_throws(csv)
    result = validate(throws)
    assert result["ours"]["median_mm"] < 0.5  # same physics: only the CSV's 1 um rounding remains
    assert result["paper_system1"]["median_mm"] > 20.0


def test_cli_json_has_the_documented_keys(tmp_path, capsys):
    t, p = _simulated_throw(1)
    csv = tmp_path / "throw.csv"
    _write_csv(csv, t, p, throw_col=True)
    assert main(["validate", "trajectories", str(csv), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("ours", "paper_system1"):
        assert set(out[key]) >= {"median_mm", "p90_mm", "max_mm", "n"}


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "spikepingpong", *args], capture_output=True, text=True,
                          timeout=120)


def test_missing_file_is_one_line_without_traceback(tmp_path):
    r = _run_cli("validate", "trajectories", str(tmp_path / "none.hdf5"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0
    assert "none.hdf5" in r.stderr and "no such file" in r.stderr


def test_wrong_layouts_are_refused(tmp_path):
    h5py = pytest.importorskip("h5py")
    bad = tmp_path / "bad.hdf5"
    with h5py.File(bad, "w") as f:
        f.create_dataset("positions", data=np.zeros((5, 3)))
    with pytest.raises(TrajectoryError, match="wrong layout"):
        load_throws(bad)
    csv = tmp_path / "bad.csv"
    csv.write_text("time,a,b\n0,1,2\n")
    with pytest.raises(TrajectoryError, match="t,x,y,z"):
        load_throws(csv)
    csv.write_text("t,x,y,z\n0,1,2,oops\n")
    with pytest.raises(TrajectoryError, match="line 2"):
        load_throws(csv)
    r = _run_cli("validate", "trajectories", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "bad.hdf5" in r.stderr


def test_bad_throws_are_named_and_left_out(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "mixed.hdf5"
    t, p = _simulated_throw(2)
    mpi = np.c_[1.37 - p[:, 1], p[:, 0], p[:, 2] + 0.739]  # back into the MPI frame
    with h5py.File(path, "w") as f:
        g = f.create_group("originals")
        for name, (tt, pp) in {"0": (t, mpi), "1": (t[:5], mpi[:5]),
                               "2": (t, np.where(np.arange(t.size)[:, None] == 7, np.nan, mpi))}.items():
            g.create_group(name)
            g[name]["time_stamps"] = tt
            g[name]["positions"] = pp
    throws, errors = load_throws(path)
    assert [th.source for th in throws] == ["mixed.hdf5:0"]
    assert any("mixed.hdf5:1" in e and "only 5 samples" in e for e in errors)
    assert any("mixed.hdf5:2" in e and "NaN" in e for e in errors)
    np.testing.assert_allclose(throws[0].p, p, atol=1e-12)  # the documented transform round-trips
    r = _run_cli("validate", "trajectories", str(path), "--json")
    assert r.returncode == 0 and "mixed.hdf5:1" in r.stderr and "Traceback" not in r.stderr
    assert json.loads(r.stdout)["ours"]["n"] == 1


def test_mpi_transform_is_the_documented_one():
    p = np.array([[0.0, 0.1, 0.739 + 0.3], [2.74, -0.2, 0.739]])
    np.testing.assert_allclose(to_world(p, "mpi"), [[0.1, 1.37, 0.3], [-0.2, -1.37, 0.0]], atol=1e-12)
    with pytest.raises(ValueError, match="frame"):
        to_world(p, "nonsense")


def test_fit_spin_recovers_a_spinning_throw():
    state = BallState([[0.0, 1.2, 0.3]], [[0.1, -5.0, 1.2]], [[60.0, 5.0, -10.0]])
    r = simulate(state, DEFAULT, 0.7, record_every=1)
    keep = np.arange(0, r.times.size, 5)
    from spikepingpong.eval import Throw, fit_initial_states
    th = Throw("sim:0", r.times[keep], r.positions[keep, 0])
    x, rms = fit_initial_states([th], DEFAULT, fit_spin=True)
    assert rms[0] < 1e-6
    np.testing.assert_allclose(x[0, 3:6], [0.1, -5.0, 1.2], atol=1e-3)
    assert abs(x[0, 6] - 60.0) < 3.0  # topspin is observable through its Magnus dip
    no_spin = validate([th], spin="none")["ours"]["median_mm"]
    with_spin = validate([th], fit_spin=True)["ours"]["median_mm"]
    assert with_spin < 1.0 < no_spin
