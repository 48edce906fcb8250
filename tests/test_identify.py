"""`identify physics`: system identification recovers known coefficients, improves real fits, and the
parameter sets it writes round-trip with their spin priors and provenance."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import need_data
from spikepingpong.cli import main
from spikepingpong.eval import Throw, load_throws
from spikepingpong.eval.identify import (
    PRIORS,
    drop_rebound,
    holdout_split,
    identify,
    launcher_priors,
)
from spikepingpong.physics import BallState, simulate
from spikepingpong.physics.params import LITERATURE
from spikepingpong.physics.sets import (
    GENERIC_SPIN_PRIOR,
    ParamSet,
    SpinPrior,
    SpinPriors,
    default_set,
    load_param_set,
    resolve,
)

MPI = ("mpi_ball_trajectories",)
TRUE = LITERATURE.replace(table_restitution=0.95, table_friction=0.24, drag_coefficient=0.43)
FIT = ("table_restitution", "table_friction", "drag_coefficient")


def _synthetic_throws(params, n=6, seed=0, noise=0.001, launch=None):
    """Launcher-like throws flown with `params`, each bouncing once, sampled at 180 Hz with noise (m)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        p0 = [rng.uniform(-0.1, 0.1), 1.37, 0.35]
        v0 = [rng.uniform(-0.3, 0.3), -rng.uniform(4.2, 5.2), rng.uniform(1.0, 1.8)]
        w0 = [rng.uniform(-60, 100), rng.uniform(-10, 10), rng.uniform(-10, 10)]
        r = simulate(BallState([p0], [v0], [w0]), params, 0.85, record_every=1)
        keep = np.arange(0, r.times.size, 6)[:140]
        z = r.positions[keep, 0] + rng.normal(0, noise, (keep.size, 3))
        out.append(Throw(f"synthetic.csv:{i}", r.times[keep] - r.times[keep][0], z, launch))
    return out


def test_identification_recovers_known_coefficients_from_synthetic_throws():
    throws = _synthetic_throws(TRUE)
    ident = identify(throws, fitted=FIT, base=LITERATURE, iterations=25)
    for k in FIT:
        true = getattr(TRUE, k)
        err = abs(ident.estimate[k] - true)
        # within 4 sigma of the truth, and the sigma itself small beside the prior's spread
        assert err < 4 * ident.sigma[k] + 1e-4, (k, ident.estimate[k], true, ident.sigma[k])
        assert ident.prior_ratio[k] < 0.3
    assert np.median(ident.rms_mm) < 1.5  # the 1 mm noise, whole trajectories through the bounce


def test_the_split_keeps_every_file_in_both_parts_and_is_seeded():
    throws = [Throw(f"{f}.hdf5:{i}", np.arange(3.0), np.zeros((3, 3))) for f in ("a", "b") for i in range(10)]
    train, held = holdout_split(throws, 0.3, seed=4)
    assert {t.source for t in train}.isdisjoint({t.source for t in held})
    assert len(train) + len(held) == 20 and len(held) == 6
    assert {t.source.split(":")[0] for t in held} == {"a.hdf5", "b.hdf5"}
    again, _ = holdout_split(throws, 0.3, seed=4)
    assert [t.source for t in again] == [t.source for t in train]
    with pytest.raises(ValueError, match="holdout"):
        holdout_split(throws, 1.0, 0)


def test_launcher_priors_are_looked_up_by_setting():
    a, b = (0.5, 0.5, 1800.0, 1800.0, 400.0), (0.5, 0.5, 1200.0, 1200.0, 1200.0)
    throws = _synthetic_throws(TRUE, n=4, launch=a)[:2] + _synthetic_throws(TRUE, n=4, seed=1, launch=b)[:2]
    ident = identify(throws, fitted=("drag_coefficient",), base=TRUE, iterations=8)
    pri = launcher_priors(throws, ident, GENERIC_SPIN_PRIOR)
    assert pri.knows(a) and pri.knows(b) and not pri.knows((1.0, 2.0)) and not pri.knows((0.5,))
    w = ident.states[:2, 6:9]
    np.testing.assert_allclose(pri.for_launch(a).mean, w.mean(0))
    # the spread of the setting's spins, their fit uncertainty and the 5 rad/s floor
    expected = np.cov(w.T) + ident.spin_cov[:2].mean(0) + 25.0 * np.eye(3)
    np.testing.assert_allclose(pri.for_launch(a).cov, expected)
    assert pri.for_launch(None) is pri.generic and pri.for_launch((9.0,)) is pri.generic


def test_a_parameter_set_round_trips_with_its_priors(tmp_path):
    prior = SpinPrior(np.array([130.0, 0.0, -5.0]), np.diag([900.0, 400.0, 200.0]))
    ps = ParamSet("trial", TRUE, SpinPriors(GENERIC_SPIN_PRIOR, (((1.0, 2.0), prior),)), {"table_friction": 0.01},
                  {"held_out": ["x:1"]}, {})
    path = tmp_path / "trial.json"
    path.write_text(json.dumps(ps.as_dict()))
    back = load_param_set(path)
    assert back.params == TRUE and back.provenance["held_out"] == ["x:1"]
    np.testing.assert_allclose(back.spin_priors.for_launch((1.0, 2.0)).cov, prior.cov)
    assert resolve(str(path)).params == TRUE
    (tmp_path / "bad.json").write_text('{"name": "x", "params": {"warp_drive": 1}}')
    with pytest.raises(ValueError, match="warp_drive"):
        load_param_set(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="positive definite"):
        SpinPrior(np.zeros(3), -np.eye(3))


def test_the_default_set_is_the_shipped_identified_one_with_provenance():
    d = default_set()
    from spikepingpong.physics import DEFAULT

    assert d.name == "mpi-identified" and d.params == DEFAULT != LITERATURE
    prov = d.provenance
    assert prov["held_out"] and prov["fitted"] and not set(prov["held_out"]) & set(prov["fitted"])
    assert all(len(f["sha256"]) == 64 for f in prov["files"])
    assert set(d.uncertainty) == set(PRIORS)
    # a coefficient the data did not identify ships at its literature value, not at a bound
    assert DEFAULT.spin_decay == LITERATURE.spin_decay


def test_the_ittf_drop_with_the_literature_set():
    assert drop_rebound(LITERATURE) == pytest.approx(0.23, abs=0.01)  # rule 2.1.3: about 23 cm from 30 cm


def test_identification_improves_the_fit_on_real_throws():
    throws, _ = load_throws(need_data(*MPI, "mn5008_no_spin.hdf5"))
    few = throws[:5]
    ident = identify(few, fitted=FIT, base=LITERATURE, iterations=15)
    from spikepingpong.eval.identify import _whole_rms_mm

    before = np.median(_whole_rms_mm(few, LITERATURE, SpinPriors()))
    after = np.median(ident.rms_mm)
    assert after < 0.8 * before, (before, after)


def test_cli_refuses_bad_input_in_one_line(tmp_path, capsys):
    assert main(["identify", "physics", str(tmp_path / "none.hdf5")]) == 2
    err = capsys.readouterr().err
    assert "none.hdf5" in err and err.strip().count("\n") == 0
    assert main(["identify", "physics", "x.hdf5", "--holdout", "1.5"]) == 2
    assert "fraction" in capsys.readouterr().err


def test_a_file_given_twice_is_refused_before_any_fit(tmp_path):
    from spikepingpong.eval.identify import identify_files

    csv = tmp_path / "throws.csv"
    th = _synthetic_throws(TRUE, n=1)[0]
    csv.write_text("t,x,y,z\n" + "".join(f"{t},{p[0]},{p[1]},{p[2]}\n" for t, p in zip(th.t, th.p, strict=True)))
    with pytest.raises(ValueError, match="twice"):
        identify_files([csv, csv])
    other = tmp_path / "sub"
    other.mkdir()
    (other / "throws.csv").write_text(csv.read_text())  # a copy: the same throws under another path
    with pytest.raises(ValueError, match="twice"):
        identify_files([csv, other / "throws.csv"])


def test_held_out_filter_checks_the_file_it_names(tmp_path, capsys):
    from spikepingpong.eval.identify import _sha256

    th = _synthetic_throws(TRUE, n=2)
    csv = tmp_path / "two.csv"
    csv.write_text("t,x,y,z,throw\n" + "".join(f"{t},{p[0]},{p[1]},{p[2]},{k}\n" for k, one in enumerate(th)
                                              for t, p in zip(one.t, one.p, strict=True)))
    ps = ParamSet("trial", TRUE, SpinPriors(), {}, {"files": [{"file": "two.csv", "sha256": _sha256(csv)}],
                                                    "held_out": ["two.csv:1"], "fitted": ["two.csv:0"]}, {})
    path = tmp_path / "trial.json"
    path.write_text(json.dumps(ps.as_dict()))
    assert main(["validate", "trajectories", str(csv), "--params", str(path), "--held-out", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["throw"] for r in out["per_throw"]] == ["two.csv:1"]  # only the held-out throw is scored
    with open(csv, "a") as fh:
        fh.write("2.0,0,0,0,9\n")  # now another file under the same name
    assert main(["validate", "trajectories", str(csv), "--params", str(path), "--held-out"]) == 2
    assert "content differs" in capsys.readouterr().err
