"""IRB 120 kinematics: FK against hand-computed poses, IK round trips, the Jacobian, and MuJoCo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikepingpong.control.ik import ik_all, ik_all_batch, ik_candidates, ik_nearest
from spikepingpong.control.kinematics import (
    Q_MAX,
    Q_MIN,
    Q_REFERENCE,
    REFERENCE_HIT,
    T_TOOL0_PADDLE,
    RobotMount,
    fk_frames,
    fk_paddle,
    fk_tool0,
    jacobian,
)


def test_fk_hand_computed_poses():
    np.testing.assert_allclose(fk_tool0(np.zeros(6))[:3, 3], [0.374, 0.0, 0.630], atol=1e-12)
    # zero pose: the flange points forward (+x), its x axis down
    np.testing.assert_allclose(fk_tool0(np.zeros(6))[:3, :3], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-12)
    # axis 1 at 90 deg turns the arm to +y
    np.testing.assert_allclose(fk_tool0(np.radians([90, 0, 0, 0, 0, 0]))[:3, 3], [0.0, 0.374, 0.630], atol=1e-12)
    # axis 2 at 90 deg lays the upper arm forward: elbow at (0.27, 0, 0.29), the forearm pointing down
    np.testing.assert_allclose(fk_tool0(np.radians([0, 90, 0, 0, 0, 0]))[:3, 3],
                               [0.270 + 0.070, 0.0, 0.290 - 0.302 - 0.072], atol=1e-12)
    # axis 5 at 90 deg bends the flange down from the wrist centre (0.302 m out)
    np.testing.assert_allclose(fk_tool0(np.radians([0, 0, 0, 0, 90, 0]))[:3, 3], [0.302, 0.0, 0.630 - 0.072],
                               atol=1e-12)
    # axis 6 only spins the flange about its own axis
    T0, T6 = fk_tool0(np.zeros(6)), fk_tool0(np.radians([0, 0, 0, 0, 0, 37]))
    np.testing.assert_allclose(T6[:3, 3], T0[:3, 3], atol=1e-12)
    np.testing.assert_allclose(T6[:3, 2], T0[:3, 2], atol=1e-12)


def test_paddle_tool_and_reference_mount():
    T = fk_paddle(np.zeros(6))
    # the face centre 0.15 m out along the flange axis; its normal the flange's -x (up at the zero pose)
    np.testing.assert_allclose(T[:3, 3], [0.374 + 0.15, 0.0, 0.630], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    assert np.linalg.det(T_TOOL0_PADDLE[:3, :3]) == pytest.approx(1.0)
    Tw = fk_paddle(Q_REFERENCE, RobotMount())
    np.testing.assert_allclose(Tw[:3, 3], REFERENCE_HIT, atol=1e-12)
    assert Tw[1, 2] > 0.8 and Tw[2, 2] > 0.2  # the face looks at the opponent, tilted up


def _random_q(rng, n):
    q = rng.uniform(Q_MIN, Q_MAX, (n, 6))
    q[:, 5] = rng.uniform(-math.pi, math.pi, n)
    return q


def _angle_diff(a, b):
    return np.abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def test_ik_round_trip_2000_poses():
    rng = np.random.default_rng(0)
    qs = _random_q(rng, 2000)
    poses = np.array([fk_tool0(q) for q in qs])
    sols = ik_all_batch(poses)
    for q, T, S in zip(qs, poses, sols, strict=True):
        ok = np.isfinite(S).all(1)
        assert ok.any()
        for s in S[ok]:  # every branch it returns reaches the pose
            np.testing.assert_allclose(fk_tool0(s), T, atol=1e-9)
        assert _angle_diff(S[ok], q).max(1).min() < 1e-7  # and the joints that made it are among them


def test_scalar_and_batch_ik_agree():
    rng = np.random.default_rng(1)
    poses = np.array([fk_tool0(q) for q in _random_q(rng, 300)])
    batch = ik_all_batch(poses)
    for T, B in zip(poses, batch, strict=True):
        S = ik_all(T)
        np.testing.assert_array_equal(np.isnan(S), np.isnan(B))
        np.testing.assert_allclose(S[np.isfinite(S)], B[np.isfinite(B)], atol=1e-12)


def test_unreachable_pose_gives_nan_and_nearest_picks_the_current_branch():
    T = np.eye(4)
    T[:3, 3] = [2.0, 0.0, 0.5]  # far beyond the 0.58 m reach
    assert np.isnan(ik_all(T)).all() and ik_candidates(T).size == 0 and ik_nearest(T, np.zeros(6)) is None
    q = np.radians([20, 10, -30, 40, 50, 350])  # joint 6 beyond 180 deg: only its +2 pi copy matches
    cands = ik_candidates(fk_tool0(q))
    assert np.any(np.all(np.abs(cands - q) < 1e-7, axis=1))
    np.testing.assert_allclose(ik_nearest(fk_tool0(q), q + 0.01), q, atol=1e-7)
    assert np.all((cands >= Q_MIN) & (cands <= Q_MAX))


def test_compiled_chain_is_the_product_of_the_published_joint_transforms():
    """fk_frames (a compiled kernel) against the chain written out with geometry's rot and transform from
    the xacro's origins and axes: the same numbers, and a fresh array on every call."""
    from spikepingpong.control.kinematics import JOINT_AXES, JOINT_ORIGINS, R_LINK6_TOOL0
    from spikepingpong.geometry import rot, transform

    rng = np.random.default_rng(5)
    for q in _random_q(rng, 50):
        T = np.eye(4)
        want = []
        for i in range(6):
            T = T @ transform(rot(JOINT_AXES[i], float(q[i])), JOINT_ORIGINS[i])
            want.append(T)
        want.append(T @ transform(R_LINK6_TOOL0, np.zeros(3)))
        got = fk_frames(q)
        assert len(got) == 7
        np.testing.assert_allclose(np.array(got), np.array(want), rtol=0, atol=1e-12)
        np.testing.assert_allclose(fk_tool0(q), want[-1], rtol=0, atol=1e-12)
    a = fk_tool0(np.zeros(6))
    a[:3, 3] = 99.0  # a caller's edit of its result changes no later result
    np.testing.assert_allclose(fk_tool0(np.zeros(6))[:3, 3], [0.374, 0.0, 0.630], atol=1e-12)
    with pytest.raises(ValueError, match="6 values"):
        fk_frames(np.zeros(5))


def test_jacobian_against_finite_differences():
    rng = np.random.default_rng(2)
    for q in _random_q(rng, 20):
        J = jacobian(q, T_TOOL0_PADDLE)
        eps = 1e-7
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = eps
            Tp, Tm = fk_tool0(q + dq) @ T_TOOL0_PADDLE, fk_tool0(q - dq) @ T_TOOL0_PADDLE
            np.testing.assert_allclose(J[:3, i], (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps), atol=1e-7)
            R = (fk_tool0(q) @ T_TOOL0_PADDLE)[:3, :3]
            W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * eps) @ R.T  # dR/dq R^T = skew(omega_i)
            np.testing.assert_allclose(J[3:, i], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-6)


def test_mujoco_model_matches_our_kinematics():
    mujoco = pytest.importorskip("mujoco")
    from spikepingpong.control.mjcf import arm_mjcf

    mount = RobotMount()
    model = mujoco.MjModel.from_xml_string(arm_mjcf(mount))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    site = model.site("paddle").id
    for q in rng.uniform(Q_MIN, Q_MAX, (25, 6)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        T = fk_paddle(q, mount)
        np.testing.assert_allclose(data.site_xpos[site], T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3), T[:3, :3], atol=1e-9)


def test_a_mounts_base_transform_is_made_once_and_handed_out_as_a_copy():
    m = RobotMount(position=(0.1, -2.0, 0.3), yaw=0.4)
    T = m.T_world_base
    c, s = math.cos(0.4), math.sin(0.4)
    np.testing.assert_allclose(T, [[c, -s, 0, 0.1], [s, c, 0, -2.0], [0, 0, 1, 0.3], [0, 0, 0, 1]], atol=1e-15)
    T[:3, 3] = 99.0  # a caller writing into its copy changes nothing for the next
    np.testing.assert_array_equal(m.T_world_base[:3, 3], [0.1, -2.0, 0.3])
    q = np.radians([10, -20, 30, 40, 50, 60])
    np.testing.assert_array_equal(fk_paddle(q, m), m.T_world_base @ fk_paddle(q))
    assert m == RobotMount(position=(0.1, -2.0, 0.3), yaw=0.4) and hash(m) == hash(RobotMount((0.1, -2.0, 0.3), 0.4))
