"""The end-to-end loop: world, controller, runtime backends, metrics, and recorded episodes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.control.kinematics import RobotMount, fk_paddle
from spikepingpong.data.dataset import DatasetError, EpisodeDataset, EpisodeWriter
from spikepingpong.eval.metrics import FAILURES, classify, summarise
from spikepingpong.physics import DEFAULT, BallState, EventKind, Events, simulate
from spikepingpong.runtime.session import SessionConfig, make_recorder, run_session


def _events(rows) -> Events:
    """Events from (kind, t, (x, y, z)) rows, for one ball."""
    n = len(rows)
    z3 = np.zeros((n, 3))
    return Events(np.zeros(n, int), np.array([r[0] for r in rows], np.int8), np.array([r[1] for r in rows], float),
                  np.array([r[2] for r in rows], float).reshape(n, 3), z3, z3, z3, np.full((n, 2), np.nan))


# -- metrics ------------------------------------------------------------------------------------------
def test_outcomes_follow_the_first_event_after_the_contact():
    tx, ty = C.TARGETS["B"]
    before = (EventKind.TABLE, 0.2, (0.0, -0.5, 0.02))  # the incoming bounce: not the return's
    cases = {
        "success": [before, (EventKind.TABLE, 0.9, (tx + 0.05, ty, 0.02))],
        "outside_circle": [before, (EventKind.TABLE, 0.9, (tx + 0.33, ty + 0.05, 0.02))],
        "wrong_quadrant": [before, (EventKind.TABLE, 0.9, (-tx, ty, 0.02))],
        "own_half": [before, (EventKind.TABLE, 0.9, (0.1, -0.3, 0.02))],
        "net": [before, (EventKind.NET, 0.8, (0.0, 0.0, 0.1)), (EventKind.FLOOR, 1.0, (0.0, 0.1, -0.74))],
        "off_table": [before, (EventKind.FLOOR, 1.1, (0.0, 2.0, -0.74))],
    }
    from spikepingpong.sim.world import own_half_bounce

    for expected, rows in cases.items():
        o = classify("B", True, 0.5, np.array([3.0, -4.0]), _events(rows))
        assert o.outcome == expected, (expected, o)
        assert o.hit and o.returned == (expected in ("success", "outside_circle", "wrong_quadrant"))
        # the world ends an episode at the return's first bounce exactly when it is on the robot's half
        assert own_half_bounce(_events(rows), 0.5) == (0.9 if expected == "own_half" else None)
    # the net first, then the robot's half: "net", and the world waits as before
    net_then_own = [(EventKind.NET, 0.7, (0.0, 0.0, 0.1)), (EventKind.TABLE, 0.8, (0.1, -0.3, 0.02))]
    assert classify("B", True, 0.5, None, _events(net_then_own)).outcome == "net"
    assert own_half_bounce(_events(net_then_own), 0.5) is None and own_half_bounce(_events([]), 0.5) is None
    assert classify("B", True, None, None, _events([before])).outcome == "missed_paddle"
    assert classify("B", False, None, None, _events([before])).outcome == "unreachable_or_late"
    assert classify("B", False, None, None, _events([before]), served=False).outcome == "serve_fault"
    with pytest.raises(ValueError, match="target"):
        classify("E", True, None, None, _events([]))


def test_success_radii_nest_and_rates_add_up():
    tx, ty = C.TARGETS["A"]
    outs = [classify("A", True, 0.0, np.array([0.0, d * 100]), _events([(EventKind.TABLE, 1.0, (tx + d, ty, 0.0))]))
            for d in (0.05, 0.15, 0.25, 0.35)]
    outs.append(classify("A", False, None, None, _events([])))
    outs.append(classify("A", False, None, None, _events([]), served=False))  # left out of the rates
    s = summarise(outs)
    assert s["shots"] == 6 and s["valid_shots"] == 5 and s["serve_faults"] == 1
    assert (s["success_10cm"], s["success_20cm"], s["success_30cm"]) == (0.2, 0.4, 0.6)
    assert s["hit_rate"] == 0.8 and s["return_rate"] == 0.8
    assert s["successes"] + sum(s["failures"].values()) == 5 and set(s["failures"]) == set(FAILURES)
    assert s["contact_mae_mm"] == pytest.approx(np.mean([5, 15, 25, 35]))


# -- the world on its own -----------------------------------------------------------------------------
def test_world_flies_the_ball_as_the_physics_does_when_the_arm_is_away():
    from spikepingpong.control.arm import SimulatedArm
    from spikepingpong.sim.camera import RgbdCamera
    from spikepingpong.sim.landing import LandingCamera
    from spikepingpong.sim.world import SpikeCameraConfig, World, WorldConfig

    # a ball to the far side of the table: it never comes near the paddle
    shot = BallState(np.array([[0.6, 1.6, 0.3]]), np.array([[0.0, -4.5, 1.0]]), np.array([[0.0, 80.0, 0.0]]))
    arm = SimulatedArm()
    arm.connect()
    world = World(shot, DEFAULT, RgbdCamera(), LandingCamera(), WorldConfig(spike=SpikeCameraConfig(enabled=False)),
                  arm=arm)
    while world.t < 0.7:
        world.step()
    t, p, _ = world.truth_arrays()
    ref = simulate(BallState(shot.p, shot.v, shot.w, world.t_launch), DEFAULT, 0.6, record_every=1)
    k = min(len(t), len(ref.times))
    assert k > 400
    np.testing.assert_allclose(t[:k], ref.times[:k], atol=1e-9)
    np.testing.assert_allclose(p[:k], ref.positions[:k, 0], atol=1e-9)
    assert world.contact is None
    # frames arrive only after their latency, each once
    frames = world.camera.read(world.t)
    assert frames and all(f.t_arrival <= world.t + 1e-9 for f in frames) and not world.camera.read(world.t)
    assert all(abs(f.t_arrival - f.t_exposure - 0.030) < 1e-9 for f in frames)


def test_the_paddle_speed_bound_holds_for_any_joint_speeds_within_the_limits():
    """The bound the world sizes its blocks within reach by: the paddle's centre moves no faster than it (a
    third of it is the margin for the pose's change), for random poses and joint speeds up to QD_MAX."""
    from spikepingpong.control.arm import SimulatedArm
    from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX
    from spikepingpong.sim.camera import RgbdCamera
    from spikepingpong.sim.landing import LandingCamera
    from spikepingpong.sim.world import World, WorldConfig

    rng = np.random.default_rng(5)
    arm = SimulatedArm()
    arm.connect()
    shot = BallState(np.array([[0.0, 1.6, 0.3]]), np.array([[0.0, -5.0, 1.0]]), np.zeros((1, 3)))
    world = World(shot, DEFAULT, RgbdCamera(), LandingCamera(), WorldConfig(), arm=arm)
    m = world.config.mount
    worst = 0.0
    for _ in range(300):
        q = rng.uniform(np.maximum(Q_MIN, -2.5), np.minimum(Q_MAX, 2.5))
        qd = QD_MAX * rng.choice([-1.0, 1.0], 6) * rng.uniform(0.7, 1.0, 6)
        world._joints = lambda q=q, qd=qd: (q, qd)
        world._paddle = None
        bound = world._paddle_speed_bound() / 1.5
        eps = 1e-6
        speed = np.linalg.norm(fk_paddle(q + eps * qd, m)[:3, 3] - fk_paddle(q, m)[:3, 3]) / eps
        worst = max(worst, speed / bound)
    assert 0.2 < worst <= 1.0


def test_within_reach_the_ball_is_flown_ahead_only_where_no_paddle_can_meet_it(monkeypatch):
    """Closed loop: blocks flown ahead within the arm's reach give the path, the contact and the outcome that
    stepping 1 ms at a time with the paddle gives (as the world did before), in fewer flights; blocks too long
    for the paddle's reach are refused after the flight and stepped with the paddle, with the same result.
    (The truth is recorded as far as the ball was flown, so the paths are compared where both have it.)"""
    import spikepingpong.sim.world as W

    def session():
        flights = []
        real = W.simulate
        monkeypatch.setattr(W, "simulate", lambda *a, **k: flights.append(1) or real(*a, **k))
        res = run_session(SessionConfig(shots=4, seed=20712, spike=False, measure_spikes=False, camera="model"))
        monkeypatch.setattr(W, "simulate", real)
        return res, len(flights)

    blocks, n_blocks = session()
    sized = W.World._clear_steps
    refused = []
    checked = W.World._clear_of_paddle

    def check(self, r):
        ok = checked(self, r)
        refused.append(not ok)
        return ok

    # blocks three times as long as sized: the check after the flight refuses the ones the paddle might meet
    monkeypatch.setattr(W.World, "_clear_steps", lambda self: min(3 * sized(self), W.CLEAR_BLOCK_MAX))
    monkeypatch.setattr(W.World, "_clear_of_paddle", check)
    long, _ = session()
    assert any(refused) and not all(refused)
    monkeypatch.setattr(W.World, "_clear_steps", lambda self: 0)  # within reach: 1 ms steps with the paddle
    steps, n_steps = session()
    assert n_blocks < 0.7 * n_steps
    hits = 0
    for a, b in [*zip(blocks.shots, steps.shots, strict=True), *zip(long.shots, steps.shots, strict=True)]:
        ta, pa, _ = a.run.world.truth_arrays()
        tb, pb, _ = b.run.world.truth_arrays()
        k = min(len(ta), len(tb))
        np.testing.assert_array_equal(pa[:k], pb[:k])
        assert (a.run.world.contact is None) == (b.run.world.contact is None)
        if a.run.world.contact is not None:
            hits += 1
            assert a.run.world.contact.t == b.run.world.contact.t
            np.testing.assert_array_equal(a.run.world.contact.offset_mm, b.run.world.contact.offset_mm)
        assert a.outcome.outcome == b.outcome.outcome and a.run.aim_time == b.run.aim_time
    assert hits >= 3


def test_a_spike_window_is_saved_only_once_it_is_over_and_only_with_the_contact():
    from spikepingpong.control.arm import SimulatedArm
    from spikepingpong.sim.camera import RgbdCamera
    from spikepingpong.sim.landing import LandingCamera
    from spikepingpong.sim.world import SpikeCameraConfig, World, WorldConfig

    shot = BallState(np.array([[0.6, 1.6, 0.3]]), np.array([[0.0, -4.5, 1.0]]), np.array([[0.0, 80.0, 0.0]]))
    arm = SimulatedArm()
    arm.connect()
    world = World(shot, DEFAULT, RgbdCamera(), LandingCamera(), WorldConfig(), arm=arm)
    for _ in range(200):
        world.step()
    n = np.array([0.0, 0.9, 0.4])
    with pytest.raises(ValueError, match="not over"):  # a window still to come is not in the ring buffer
        world.save_spike_window(world.t - 0.001, np.array([0.0, -1.5, 0.2]), n)
    assert not world.save_spike_window(world.t, np.array([np.nan, -1.5, 0.2]), n)  # a non-finite request is none
    assert world.spike is None and world.spike_missed is None
    # a window before any contact records nothing and leaves the camera waiting for the stroke's
    assert not world.save_spike_window(world.t - 0.05, np.array([0.0, -1.5, 0.2]), n)
    assert world.spike is None and world.spike_missed.startswith("no contact")
    assert not world._spike_done
    with pytest.raises(ValueError, match="trigger"):
        SpikeCameraConfig(trigger="sound")
    # the window's length by trigger (8 ms around the measured turn, 10 ms around a prediction), or as given
    assert SpikeCameraConfig().window_ticks == 160 and SpikeCameraConfig(trigger="predicted").window_ticks == 200
    assert SpikeCameraConfig(ticks=100).window_ticks == 100
    assert SpikeCameraConfig().half_window_s == pytest.approx(4e-3)
    with pytest.raises(ValueError, match="ticks"):
        SpikeCameraConfig(ticks=0)
    with pytest.raises(ValueError, match="spike_trigger"):
        SessionConfig(spike_trigger="sound")


def test_an_own_half_return_ends_the_episode_at_its_bounce():
    """A return whose first bounce is on the robot's half is a fault whatever the ball does next: the episode
    ends there (it used to run on to 1.5 s after the contact), with the outcome the whole flight would give."""
    from spikepingpong.sim.world import own_half_bounce

    res = run_session(SessionConfig(shots=5, seed=20722, stroke="fixed", camera="model", spike=False,
                                    measure_spikes=False))
    own = [x for x in res.shots if x.outcome.outcome == "own_half"]
    assert len(own) >= 2
    for x in own:
        w = x.run.world
        bounce = own_half_bounce(w.events, w.contact.t)
        assert bounce is not None and bounce <= w.t_end <= bounce + 2e-3 and w.t_end < w.contact.t + 1.0
        assert w.landing is None and x.outcome.landing_xy[1] <= 0
        assert classify(x.run.target, True, w.contact.t, w.contact.offset_mm, w.events).outcome == "own_half"


@pytest.mark.slow
def test_the_measured_trigger_catches_the_contacts_the_predicted_one_misses():
    # the same shots (System 1, camera model), the two triggers: the measured one centres every window
    # within 3 ms of its contact; the predicted one centres it on System 1's time, 5-15 ms off, and misses
    kw = dict(shots=6, seed=3, camera="model", spike=True, measure_spikes=True)
    runs = {tr: run_session(SessionConfig(spike_trigger=tr, **kw), keep_spikes=True)
            for tr in ("measured", "predicted")}
    offs = {}
    for tr, res in runs.items():
        hits = [x for x in res.shots if x.run.world.contact is not None]
        offs[tr] = [abs(x.run.world.spike.t0 + 0.5 * x.run.world.spike.spikes.shape[0] / x.run.world.spike.rate_hz
                        - x.run.world.contact.t) for x in hits if x.run.world.spike is not None]
        assert len(hits) >= 3 and res.summary["spike_labels"]["contacts"] == len(hits)
    assert len(offs["measured"]) == runs["measured"].summary["spike_labels"]["contacts"]
    assert {x.run.world.spike.spikes.shape[0] for x in runs["measured"].shots if x.run.world.spike} == {160}
    assert max(offs["measured"]) < 3e-3
    assert runs["measured"].summary["spike_labels"]["missed_window"] == 0
    assert np.median(offs["predicted"] or [1.0]) > 2 * np.median(offs["measured"])
    assert (runs["predicted"].summary["spike_labels"]["measured"]
            <= runs["measured"].summary["spike_labels"]["measured"])


def test_controller_never_imports_the_simulator():
    code = ("import sys, spikepingpong.runtime.controller; "
            "print([m for m in sys.modules if m.startswith(('spikepingpong.sim', 'spikepingpong.bench'))])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_controller_rejects_a_bad_stroke_and_ignores_a_nan_correction():
    from spikepingpong.perception.calibration import Intrinsics
    from spikepingpong.perception.system1 import system1_predict
    from spikepingpong.runtime.controller import Controller, SkipKind
    from spikepingpong.sim.camera import CameraConfig

    cfg = CameraConfig()
    intr = Intrinsics(cfg.K, np.zeros(5), cfg.width, cfg.height)
    nan_model = Controller(intr, np.eye(4), correction=lambda ctx: np.array([np.nan, 1.0]))
    for k in range(10):
        nan_model._hist.append((np.array([0.0, -0.5 - 0.05 * k, 0.2]), np.array([0.0, -4.0, 0.0])))
    pred = system1_predict(np.array([0.0, -0.6, 0.2]), np.array([0.0, -4.0, 0.5]), 0.0)
    ctx = nan_model._context(pred, 0.0)
    assert ctx.count == 10 and ctx.mask.all()
    d_mm, dt = nan_model._correction(ctx)
    assert np.all(d_mm == 0.0) and dt == 0.0
    calls = []
    bad = Controller(intr, np.eye(4), stroke_policy=lambda ctx: calls.append(1) or np.array([np.nan, 0.0, 0.0]))
    bad._hist.extend(nan_model._hist)
    # a NaN stroke skips the shot with a typed reason; it does not end the session
    assert not bad._maybe_plan(pred, np.zeros(2), -0.3, bad._context(pred, 0.0))
    assert bad.skip_reason.kind == SkipKind.POLICY and "finite" in bad.skip_reason.detail
    assert bad.plan is None and bad.move is None and bad.stroke is None
    assert not bad._maybe_plan(pred, np.zeros(2), -0.29, bad._context(pred, 0.01))  # later frames: still skipped
    assert len(calls) == 1


def test_history_holds_only_accepted_states_with_an_explicit_count(monkeypatch):
    import spikepingpong.runtime.controller as mod
    from spikepingpong.interfaces import Frame
    from spikepingpong.perception.calibration import Intrinsics
    from spikepingpong.sim.camera import CameraConfig

    cfg = CameraConfig()
    ctl = mod.Controller(Intrinsics(cfg.K, np.zeros(5), cfg.width, cfg.height), np.eye(4),
                         mod.ControllerConfig(predictor="physics"))
    ctl.reset(np.zeros(6), "A")
    # 3-D points straight into the filter: a clean flight, one wild outlier, a repeated frame
    pts = [(0.02 * k, np.array([0.0, 1.0 - 0.1 * k, 0.3])) for k in range(6)]
    pts.insert(4, (0.07, np.array([0.5, 0.5, 1.5])))  # the EKF's gate refuses it
    pts.append(pts[-1])  # the same exposure again
    monkeypatch.setattr(ctl, "_detect", lambda frame: object())
    for t, p in pts:
        monkeypatch.setattr(mod, "locate", lambda *a, p=p: p)
        ctl.on_frame(Frame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32), t, t + 0.03), t + 0.03)
    ps, vs, n = ctl.history()
    accepted = [f.accepted for f in ctl.frames]
    assert accepted.count(True) == n == 5  # the first point only starts the EKF; outlier and repeat refused
    assert not accepted[4] and not accepted[-1]
    assert np.all(ps[: 10 - n] == 0) and np.all(np.abs(ps[10 - n:, 0]) < 0.05)


# -- the whole loop -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def five_shots():
    return run_session(SessionConfig(shots=5, seed=0, spike=True, measure_spikes=True), keep_spikes=True)


@pytest.mark.slow
def test_seeded_five_shot_session_reaches_the_paddle(five_shots):
    s, shots = five_shots.summary, five_shots.shots
    hits = [x for x in shots if x.run.world.contact is not None]
    assert len(hits) >= 2, [x.outcome.outcome for x in shots]
    # the metrics are the truth's, counted; serves that never reach the robot are left out of the rates
    faults = [x for x in shots if x.outcome.outcome == "serve_fault"]
    assert all(x.run.crossing is None and x.run.world.contact is None for x in faults)
    assert s["valid_shots"] == 5 - len(faults) and s["hit_rate"] == len(hits) / s["valid_shots"]
    assert s["successes"] + sum(s["failures"].values()) + s["serve_faults"] == 5
    assert s["success_10cm"] <= s["success_20cm"] <= s["success_30cm"] <= s["return_rate"] <= s["hit_rate"]
    offsets = np.array([x.run.world.contact.offset_mm for x in hits])
    assert s["contact_mae_mm"] == pytest.approx(np.linalg.norm(offsets, axis=1).mean())
    assert np.all(np.linalg.norm(offsets, axis=1) <= 1000 * C.PADDLE_RADIUS + 1e-6)
    for x in hits:  # the contact lies on the paddle where the arm's joints put it
        c = x.run.world.contact
        assert abs((c.p_ball - c.paddle_centre) @ c.paddle_rotation[:, 2] - C.BALL_RADIUS) < 2e-3
        assert x.outcome.outcome in ("success", "outside_circle", "wrong_quadrant", "own_half", "net", "off_table")
    # the spike camera's window was saved around the contact the RGB-D track measured (the measured
    # trigger): every contact is in its window (System 1's prediction, 5-15 ms off, missed half of them
    # with the predicted one), centred within 3 ms of the truth but not on it, and measured to 2 mm
    caught = [x for x in hits if x.spike["in_window"]]
    err = [np.abs(x.spike["error_mm"]) for x in caught if x.spike["ok"]]
    assert len(caught) == len(hits) and len(err) >= len(caught) - 1 and np.all(np.array(err) < 2.0)
    assert s["spike_labels"]["missed_window"] == 0
    assert all(x.spike["reason"] for x in hits if not x.spike["ok"])
    for x in caught:
        rec, c = x.run.world.spike, x.run.world.contact
        centre = rec.t0 + 0.5 * rec.spikes.shape[0] / rec.rate_hz
        assert abs(centre - c.t) < 3e-3 and centre != pytest.approx(c.t, abs=1e-6)
    # the aim came from rendered frames: System 1 within 15 cm of the true crossing
    aims = [x for x in shots if x.run.aim is not None and x.run.crossing is not None]
    assert aims and all(np.linalg.norm(x.run.aim - x.run.crossing[1]) < 0.15 for x in aims)
    t = s["timing"]
    assert np.isfinite(t["frame_compute_ms"]["p99"]) and t["frame_overruns"] <= len(shots[0].run.frames)
    assert s["safety"]["rejected_nonfinite"] == 0
    json.dumps(s, allow_nan=False)


@pytest.mark.slow
def test_same_seed_same_session():
    a = run_session(SessionConfig(shots=2, seed=4, spike=False, measure_spikes=False)).summary["per_shot"]
    b = run_session(SessionConfig(shots=2, seed=4, spike=False, measure_spikes=False)).summary["per_shot"]
    assert a == b
    c = run_session(SessionConfig(shots=2, seed=5, spike=False, measure_spikes=False)).summary["per_shot"]
    assert c != a


@pytest.mark.slow
def test_sim_egm_backend_drives_the_fake_controller_over_loopback():
    res = run_session(SessionConfig(shots=2, seed=1, backend="sim-egm", spike=False, measure_spikes=False))
    assert len(res.shots) == 2
    for x in res.shots:
        cyc = x.run.cycles
        assert len(cyc.t) > 100  # the EGM cycle ran every 4 ms of the shot
        q, cmd = np.array(cyc.q), np.array(cyc.cmd_q)
        assert np.all(np.isfinite(cmd))
        assert x.outcome.outcome in FAILURES + ("success",)
    moved = [x for x in res.shots if x.run.swing_planned or x.run.world.contact is not None]
    assert moved, [x.run.skip_reason for x in res.shots]
    x = moved[0]
    q, cmd = np.array(x.run.cycles.q), np.array(x.run.cycles.cmd_q)
    assert np.ptp(q[:, 1]) > np.radians(2)  # the fake robot followed the commands over UDP
    t = res.summary["timing"]
    # paced by the wall clock: never faster than real time (it may fall behind on a loaded machine); the wall
    # time runs from the first tick's due time to the end of the last or to the world's clock, whichever is
    # later, so a shot that kept pace reads exactly 1
    assert t["real_time_factor"] is not None and 0.25 < t["real_time_factor"] <= 1.0 + 1e-12
    for x in res.shots:
        assert x.run.timing.wall_s >= x.run.timing.sim_s > 0.3


def _loaded_kernels() -> dict[str, int]:
    """Every compiled kernel of the package's modules: how many builds of it are loaded in this process."""
    from numba.core.registry import CPUDispatcher

    out = {}
    for name, module in list(sys.modules.items()):
        if name.startswith("spikepingpong"):
            for attr, value in list(vars(module).items()):
                if isinstance(value, CPUDispatcher):
                    out[f"{name}.{attr}"] = len(value.overloads)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("stroke,system2,spike", [("fixed", "none", False), ("random", "shipped", True)])
def test_the_warm_up_shots_leave_the_session_s_shots_as_they_were(stroke, system2, spike):
    from spikepingpong.runtime.session import SessionRunner, shot_row

    cfg = SessionConfig(shots=2, seed=20727, camera="model", stroke=stroke, system2=system2, spike=spike,
                        measure_spikes=spike)
    plain, warmed = SessionRunner(cfg), SessionRunner(cfg)
    assert 1 <= warmed._warm_up() <= 3
    for i in range(2):
        assert shot_row(warmed.run_shot(i)) == shot_row(plain.run_shot(i))


@pytest.mark.slow
def test_sim_egm_loads_no_kernel_inside_the_real_time_loop():
    # a first call of a compiled kernel (a load from numba's cache) cost 15-35 ms inside a 1 ms tick: the
    # runner's warm-up shots on the simulated clock make them before the rig starts
    from spikepingpong.runtime.session import SessionRunner

    runner = SessionRunner(SessionConfig(shots=1, seed=1, backend="sim-egm", spike=False, measure_spikes=False))
    try:
        before = _loaded_kernels()
        # the warm-up met the ball: the strike's planning and the contact's kernels are among those loaded
        assert before.get("spikepingpong.control.kinematics._jacobian_kernel", 0) > 0, sorted(before)
        shot = runner.run_shot(0)
        after = _loaded_kernels()
    finally:
        runner.close()
    assert shot.run.timing.sim_s > 0.3
    assert {k: v for k, v in after.items() if v != before.get(k, 0)} == {}


# -- datasets -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_dataset_round_trip(five_shots, tmp_path):
    from spikepingpong.version import code_version

    rec = make_recorder(tmp_path / "ds", "launcher-center-v0", 0)
    for x in five_shots.shots:
        rec(x)
    ds = EpisodeDataset(tmp_path / "ds")
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 250 and info["total_episodes"] == 5
    assert info["total_frames"] == sum(len(x.run.cycles.t) for x in five_shots.shots)
    for i, x in enumerate(five_shots.shots):
        e = ds.episode(i)
        assert e["outcome"] == x.outcome.outcome and e["length"] == len(x.run.cycles.t)
        assert e["spike_trigger"] == "measured" and e["code_version"] == code_version()  # written in memory too
        np.testing.assert_allclose(ds.array(i, "observation.state"), np.array(x.run.cycles.q), atol=1e-6)
        np.testing.assert_allclose(ds.array(i, "action"), np.array(x.run.cycles.cmd_q), atol=1e-6)
        assert ds.measurements(i).num_rows == len(x.run.frames)
        paddle = ds.array(i, "truth.paddle")
        T = fk_paddle(x.run.cycles.q[-1], RobotMount())
        np.testing.assert_allclose(paddle[-1, :3], T[:3, 3], atol=1e-5)
        if x.run.world.spike is not None:
            spikes, side = ds.spikes(i)
            assert np.array_equal(spikes, x.run.world.spike.spikes)
            assert side["truth_offset_mm"] == pytest.approx(list(x.run.world.contact.offset_mm))
        else:
            assert ds.spikes(i) is None
    assert ds.tasks()[0].startswith("return the ball to region")
    stats = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    assert len(stats["observation.state"]["mean"]) == 6


def _tiny(n: int) -> dict[str, np.ndarray]:
    return {"timestamp": np.arange(n) * 0.004, "observation.state": np.ones((n, 6), np.float32) * n,
            "action": np.zeros((n, 6), np.float32)}


def test_a_crash_mid_episode_loses_no_completed_episode(tmp_path, monkeypatch):
    import spikepingpong.data.dataset as D

    w = EpisodeWriter(tmp_path / "ds")
    w.add_episode(_tiny(5), "task", {"outcome": "success"})
    w.add_episode(_tiny(7), "task", {"outcome": "net"})

    def crash(self):
        raise KeyboardInterrupt("the power went")

    monkeypatch.setattr(D.EpisodeWriter, "_write_meta", crash)
    with pytest.raises(KeyboardInterrupt):
        w.add_episode(_tiny(9), "task", {"outcome": "own_half"})  # its data file is written, its listing is not
    monkeypatch.undo()
    ds = EpisodeDataset(tmp_path / "ds")
    assert len(ds) == 2 and [ds.episode(i)["length"] for i in range(2)] == [5, 7]
    assert ds.frames(1).num_rows == 7
    assert not list((tmp_path / "ds").rglob("*.tmp"))
    # a new writer continues after the last complete episode, over the crashed one's files
    w2 = EpisodeWriter(tmp_path / "ds")
    assert w2.add_episode(_tiny(3), "task", {"outcome": "success"}) == 2
    ds = EpisodeDataset(tmp_path / "ds")
    assert len(ds) == 3 and ds.frames(2).num_rows == 3 and ds.episode(2)["dataset_from_index"] == 12
    stats = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    assert stats["observation.state"]["count"][0] == 15


@pytest.mark.slow
def test_a_crash_in_the_session_keeps_the_recorded_episodes(tmp_path):
    rec = make_recorder(tmp_path / "ds", "launcher-center-v0", 2)

    def stop(i, shot):
        if i == 1:
            raise RuntimeError("crash after the second episode")

    with pytest.raises(RuntimeError, match="crash"):
        run_session(SessionConfig(shots=4, seed=2, spike=False, measure_spikes=False), progress=stop, recorder=rec)
    ds = EpisodeDataset(tmp_path / "ds")
    assert len(ds) == 2 and all(ds.frames(i).num_rows == ds.episode(i)["length"] for i in range(2))


def test_recorded_episodes_say_how_their_spike_window_was_chosen_and_by_which_code(tmp_path):
    from spikepingpong.training.system2 import extract
    from spikepingpong.version import code_version

    rec = make_recorder(tmp_path / "ds", "launcher-center-v0", 3, camera="model")
    run_session(SessionConfig(shots=3, seed=3, camera="model", spike_trigger="predicted"), recorder=rec)
    ds = EpisodeDataset(tmp_path / "ds")
    assert [ds.episode(i)["spike_trigger"] for i in range(3)] == ["predicted"] * 3
    assert {ds.episode(i)["code_version"] for i in range(3)} == {code_version()}
    _, info = extract(tmp_path / "ds")  # System 2's model card takes its labels' provenance from these
    assert info["recorded_with"] == {"spike_triggers": ["predicted"], "code_versions": [code_version()]}


def test_bad_datasets_are_clear_errors(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset"):
        EpisodeDataset(tmp_path)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        EpisodeDataset(tmp_path)
    w = EpisodeWriter(tmp_path / "ok")
    with pytest.raises(DatasetError, match="rows"):
        w.add_episode({"timestamp": np.zeros(3), "action": np.zeros((2, 6))}, "t", {})
    w.add_episode(_tiny(2), "t", {})
    with pytest.raises(DatasetError, match="features"):
        w.add_episode({"timestamp": np.zeros(2), "other": np.zeros(2)}, "t", {})
    with pytest.raises(DatasetError, match="fps"):
        EpisodeWriter(tmp_path / "ok", fps=60)


@pytest.mark.slow
def test_a_random_stroke_shot_reruns_alone_with_the_same_draws():
    cfg = dict(seed=3, stroke="random", spike=False, measure_spikes=False)
    three = run_session(SessionConfig(shots=3, **cfg)).shots
    alone = run_session(SessionConfig(shots=1, first=2, **cfg)).shots[0]
    assert alone.index == 2 and alone.run.stroke is not None
    np.testing.assert_array_equal(alone.run.stroke, three[2].run.stroke)
    assert alone.run.target == three[2].run.target


@pytest.mark.slow
def test_a_decision_acts_only_after_its_compute():
    from spikepingpong.control.strike import READY_Q
    from spikepingpong.runtime.controller import ComputeModel, ControllerConfig

    slow = ControllerConfig(compute=ComputeModel(plan_s=0.060))  # 60 ms to plan: a slow policy's cost
    res = run_session(SessionConfig(shots=2, seed=1, spike=False, measure_spikes=False, controller=slow))
    assert res.summary["compute"]["plan_s"] == 0.060 and res.summary["compute"]["mode"] == "declared"
    assert any(f.new_plan for s in res.shots for f in s.run.frames)  # something was decided
    for shot in res.shots:
        r = shot.run
        first = next((f for f in r.frames if f.new_plan), None)
        if first is None:
            continue
        assert first.charged_s >= 0.060
        t = np.asarray(r.cycles.t)
        moved = t[[not np.allclose(q, READY_Q) for q in r.cycles.cmd_q]]
        # frames are handed over on the tick they arrive: the first decision cannot act before then + compute
        assert moved.size and moved[0] >= first.t_arrival + first.charged_s - 1e-9


def test_late_corrections_move_the_last_decision_towards_the_hit_and_stay_within_the_gate():
    """A re-plan the arm cannot make in the time left becomes a late correction of the swing under way: the
    last decision comes nearer the hit, and nothing it commands makes the gate bound a motion."""
    from spikepingpong.runtime.controller import ControllerConfig
    from spikepingpong.runtime.session import SessionRunner

    leads, counts = {}, {}
    for late in (False, True):
        runner = SessionRunner(SessionConfig(shots=6, seed=20702, spike=False, measure_spikes=False,
                                             camera="model", controller=ControllerConfig(predictor="physics",
                                                                                         late_correction=late)))
        lead, n = [], 0
        for i in range(6):
            s = runner.run_shot(i)
            c, ctl = s.run.world.contact, runner.controller
            n += ctl.late_corrections
            cm = ctl.config.compute
            for f in ctl.frames:  # a correction acts only after its own compute, beside the failed re-plan's
                if f.late_correction:
                    assert f.charged_s >= cm.perceive_physics_s + cm.plan_s + cm.correct_s - 1e-12
            assert s.run.safety["clamped_motion"] == 0 and s.run.safety["clamped_limits"] == 0
            if c is not None and ctl._decisions:
                lead.append(c.t - ctl._decisions[-1][0])
                if late and ctl.late_corrections:  # the paddle met the ball where the corrected plan put it
                    centre = ctl.aim - C.BALL_RADIUS * ctl.face_normal + ctl.reach_shift
                    assert np.linalg.norm(c.paddle_centre - centre) < 0.003
        runner.close()
        leads[late], counts[late] = np.mean(lead), n
    assert counts[False] == 0 and counts[True] >= 3
    assert leads[True] < leads[False] - 0.015


def test_late_correction_frames_are_recorded_and_impact_learns_from_the_plan_its_stroke_came_from(tmp_path):
    """A late correction's frame is a plan (System 2 is asked there and its answer used) but not the one the
    stroke came from: the dataset marks it, and IMPACT's demonstrations take the last plan that is not one."""
    from spikepingpong.data.dataset import EpisodeDataset
    from spikepingpong.runtime.controller import ControllerConfig
    from spikepingpong.training.impact import extract

    root = tmp_path / "teacher"
    cfg = SessionConfig(shots=6, seed=20702, stroke="planner", spike=False, measure_spikes=False, camera="model",
                        controller=ControllerConfig(predictor="physics"))
    res = run_session(cfg, recorder=make_recorder(root, cfg.scenario, cfg.seed, "physics", "none", "planner"))
    rows = res.summary["per_shot"]
    assert sum(r["late_corrections"] for r in rows) >= 3
    ds = EpisodeDataset(root)
    demos, _ = extract(root)
    checked = 0
    for i, e in enumerate(ds.episode_rows()):
        m = ds.measurements(i)
        if m is None:
            continue
        new_plan = m.column("new_plan").to_numpy(zero_copy_only=False).astype(bool)
        late = m.column("late_correction").to_numpy(zero_copy_only=False).astype(bool)
        assert late.sum() == rows[i]["late_corrections"] and not np.any(late & ~new_plan)
        key = (e["session_seed"] if "session_seed" in e else cfg.seed, rows[i]["shot"])
        match = [j for j in range(len(demos)) if tuple(demos.keys[j]) == key]
        if not match or not late.any():
            continue
        chosen = np.flatnonzero(new_plan & ~late)[-1]
        hits = np.stack(m.column("hit_point").to_numpy(zero_copy_only=False))
        np.testing.assert_allclose(demos.hit[match[0]], hits[chosen])  # not the correction's later point
        assert not np.allclose(hits[chosen], hits[np.flatnonzero(new_plan)[-1]])
        checked += 1
    assert checked >= 1
