"""The RNN-based hit predictor: its target (the measured crossing), its NumPy forward pass against torch,
training, the checkpoint's checks, and the controller's wiring."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.perception.ema import HISTORY
from spikepingpong.perception.rnn import RnnHitModel, RnnHitPredictor
from spikepingpong.training.rnn import measured_crossing, save, train
from spikepingpong.training.system2 import split_of


def test_the_measured_crossing_of_a_parabola_and_a_turned_ball():
    t = np.arange(0, 0.3, 1 / 60)
    y_hit = C.HITTING_PLANE_Y
    p = np.c_[0.1 + 0.2 * t, y_hit + 1.0 - 5.0 * t, 0.3 + 1.0 * t - 4.9 * t**2]
    (x, z), tc = measured_crossing(t, p)
    assert tc == pytest.approx(0.2, abs=1e-9)
    assert x == pytest.approx(0.14, abs=1e-9) and z == pytest.approx(0.3 + 0.2 - 4.9 * 0.04, abs=1e-9)
    turned = p.copy()
    after = t > 0.21
    turned[after, 1] = y_hit + 5.0 * (t[after] - 0.2)  # hit back at the plane: only the way in counts
    assert measured_crossing(t, turned)[1] == pytest.approx(0.2, abs=1e-6)
    assert measured_crossing(t[:3], p[:3]) is None


def _samples(n=300, seed=0):
    rng = np.random.default_rng(seed)
    k = HISTORY
    tt = np.arange(k) / 60.0
    p0 = np.c_[rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.3, n), rng.uniform(0.1, 0.3, n)]
    v = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-6, -4, n), rng.uniform(-0.5, 0.5, n)]
    pos = p0[:, None] + v[:, None] * tt[None, :, None]
    dt = (C.HITTING_PLANE_Y - pos[:, -1, 1]) / v[:, 1]
    target = np.c_[pos[:, -1, 0] + v[:, 0] * dt, pos[:, -1, 2] + v[:, 2] * dt, dt]
    return {"positions": pos, "velocities": np.repeat(v[:, None], k, 1), "mask": np.ones((n, k), bool),
            "target": target, "keys": np.c_[np.zeros(n, int), np.arange(n)],
            "split": np.array([split_of(0, i) for i in range(n)])}


def test_training_learns_and_the_numpy_forward_is_torchs(tmp_path):
    s = _samples()
    weights, hist = train(s, epochs=30, seed=0)
    assert min(hist["val_loss"]) < 0.2 * hist["val_loss"][0]
    path = tmp_path / "rnn.npz"
    save(path, weights, {"data": "synthetic"})
    model = RnnHitModel(path)
    va = s["split"] == "val"
    pred = model.predict(s["positions"][va], s["velocities"][va], s["mask"][va])
    assert np.mean(np.abs(pred[:, 2] - s["target"][va, 2])) < 0.5 * np.std(s["target"][va, 2])
    torch = pytest.importorskip("torch")
    rnn = torch.nn.RNN(7, weights["rnn.weight_hh_l0"].shape[0], batch_first=True)
    head = torch.nn.Linear(weights["head.weight"].shape[1], 3)
    rnn.load_state_dict({k[4:]: torch.as_tensor(v) for k, v in weights.items() if k.startswith("rnn.")})
    head.load_state_dict({k[5:]: torch.as_tensor(v) for k, v in weights.items() if k.startswith("head.")})
    from spikepingpong.perception.rnn import rnn_inputs

    x = torch.as_tensor(rnn_inputs(s["positions"][va], s["velocities"][va], s["mask"][va], model.norm),
                        dtype=torch.float32)
    with torch.no_grad():
        ref = head(rnn(x)[1][-1]).numpy() * model.norm["y_std"] + model.norm["y_mean"]
    np.testing.assert_allclose(pred, ref, rtol=1e-4, atol=1e-5)
    # the controller's predictor: a crossing in the workspace, in the future
    hp = RnnHitPredictor(model)
    i = int(np.flatnonzero(va)[0])
    got = hp(s["positions"][i], s["velocities"][i], s["mask"][i], 1.0, s["velocities"][i, -1])
    assert got.point[1] == C.HITTING_PLANE_Y and got.time > 1.0


def test_a_bad_rnn_checkpoint_is_refused_and_the_controller_needs_one(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a hit-predictor \\(RNN\\) checkpoint"):
        RnnHitModel(junk)
    from spikepingpong.perception.calibration import Intrinsics
    from spikepingpong.runtime.controller import Controller, ControllerConfig
    from spikepingpong.sim.camera import CameraConfig

    cfg = CameraConfig()
    with pytest.raises(ValueError, match="hit_model"):
        Controller(Intrinsics(cfg.K, np.zeros(5), cfg.width, cfg.height), np.eye(4),
                   ControllerConfig(predictor="rnn"))


def test_the_measured_crossing_ends_the_incoming_leg_at_the_contact_not_at_the_first_step_back():
    """A contact 5 ms after a frame and a slow return: the next point is still nearer the robot, so the
    first step away comes a frame late; the crossing comes from the leg before the contact."""
    from spikepingpong.constants import GRAVITY, HITTING_PLANE_Y
    from spikepingpong.training.rnn import measured_crossing

    t = np.arange(30) / 60.0
    t_c = t[20] + 0.005
    y_c = HITTING_PLANE_Y + 0.05  # met 5 cm before the plane: the crossing would have been 12.5 ms later
    y = np.where(t < t_c, y_c + 4.0 * (t_c - t), y_c + 1.5 * (t - t_c))
    z = 0.3 + 0.5 * (t - t_c) - 0.5 * GRAVITY * (t - t_c) ** 2
    p = np.c_[0.1 + 0.2 * (t - t_c), y, z]
    assert p[21, 1] < p[20, 1]  # the frame after the contact is still nearer the robot
    xz, t_cross = measured_crossing(t, p)
    assert t_cross == pytest.approx(t_c + 0.0125, abs=2e-4)
    s = 0.0125
    np.testing.assert_allclose(xz, [0.1 + 0.2 * s, 0.3 + 0.5 * s - 0.5 * GRAVITY * s**2], atol=1e-3)
