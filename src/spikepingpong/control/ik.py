"""Closed-form inverse kinematics of the IRB 120 (OPW: ortho-parallel basis, spherical wrist).

Brandstötter, Angerer and Hofbaur (2014) give every solution in closed form: two shoulder
solutions (theta1), two elbow solutions for each (theta2, theta3), and two wrist flips, 8 in all.
``ik_all`` returns them in that fixed order, NaN where a branch is unreachable. Two forms of the same
equations: a scalar one with the math module (fast for one pose) and a vectorised one over poses
(fast for batches); the tests check them against each other and against forward kinematics.
"""

from __future__ import annotations

import math

import numpy as np

from spikepingpong.control.kinematics import OPW, OPW_OFFSETS, Q_MAX, Q_MIN

_A1, _A2, _B = OPW["a1"], OPW["a2"], OPW["b"]
_C1, _C2, _C3, _C4 = OPW["c1"], OPW["c2"], OPW["c3"], OPW["c4"]
_KAPPA2 = _A2 * _A2 + _C3 * _C3
_ATAN_A2_C3 = math.atan2(_A2, _C3)
_TWO_PI = 2 * math.pi


def _wrap(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


def _acos(x: float) -> float:
    return math.acos(x) if -1.0 <= x <= 1.0 else math.nan


def ik_all(T: np.ndarray) -> np.ndarray:
    """All 8 OPW branches (8, 6) rad for T_base_tool0 (4x4); a row is NaN where unreachable.

    Joint limits are not applied here (see ``ik_candidates``); angles are wrapped to [-pi, pi).
    """
    R = T[:3, :3]
    r13, r23, r33 = float(R[0, 2]), float(R[1, 2]), float(R[2, 2])
    cx = float(T[0, 3]) - _C4 * r13
    cy = float(T[1, 3]) - _C4 * r23
    cz = float(T[2, 3]) - _C4 * r33
    rho2 = cx * cx + cy * cy - _B * _B
    out = np.full((8, 6), np.nan)
    if rho2 < 0:
        return out
    nx1 = math.sqrt(rho2) - _A1
    t1a = math.atan2(cy, cx)
    t1b = math.atan2(_B, nx1 + _A1)
    th1 = (t1a - t1b, t1a + t1b - math.pi)
    dz = cz - _C1
    s1_2 = nx1 * nx1 + dz * dz
    nx2 = nx1 + 2 * _A1
    s2_2 = nx2 * nx2 + dz * dz
    c2_2 = _C2 * _C2
    k = 2 * _C2 * math.sqrt(_KAPPA2)
    a_i = _acos((s1_2 + c2_2 - _KAPPA2) / (2 * math.sqrt(s1_2) * _C2)) if s1_2 > 0 else math.nan
    a_ii = _acos((s2_2 + c2_2 - _KAPPA2) / (2 * math.sqrt(s2_2) * _C2)) if s2_2 > 0 else math.nan
    b_i = math.atan2(nx1, dz)
    b_ii = math.atan2(nx2, dz)
    e_i = _acos((s1_2 - c2_2 - _KAPPA2) / k)
    e_ii = _acos((s2_2 - c2_2 - _KAPPA2) / k)
    arms = (
        (th1[0], -a_i + b_i, e_i - _ATAN_A2_C3),
        (th1[0], a_i + b_i, -e_i - _ATAN_A2_C3),
        (th1[1], -a_ii - b_ii, e_ii - _ATAN_A2_C3),
        (th1[1], a_ii - b_ii, -e_ii - _ATAN_A2_C3),
    )
    r11, r21, r31 = float(R[0, 0]), float(R[1, 0]), float(R[2, 0])
    r12, r22, r32 = float(R[0, 1]), float(R[1, 1]), float(R[2, 1])
    for j, (t1, t2, t3) in enumerate(arms):
        if math.isnan(t2) or math.isnan(t3):
            continue
        s1, c1 = math.sin(t1), math.cos(t1)
        s23, c23 = math.sin(t2 + t3), math.cos(t2 + t3)
        m = r13 * s23 * c1 + r23 * s23 * s1 + r33 * c23
        t5 = math.atan2(math.sqrt(max(0.0, 1.0 - m * m)), m)
        t4 = math.atan2(r23 * c1 - r13 * s1, r13 * c23 * c1 + r23 * c23 * s1 - r33 * s23)
        t6 = math.atan2(r12 * s23 * c1 + r22 * s23 * s1 + r32 * c23, -r11 * s23 * c1 - r21 * s23 * s1 - r31 * c23)
        for f, (w4, w5, w6) in enumerate(((t4, t5, t6), (t4 + math.pi, -t5, t6 - math.pi))):
            th = (t1, t2, t3, w4, w5, w6)
            out[2 * j + f] = [_wrap(th[i] + OPW_OFFSETS[i]) for i in range(6)]
    return out


def ik_all_batch(T: np.ndarray) -> np.ndarray:
    """``ik_all`` for a batch of poses T (N, 4, 4) -> (N, 8, 6) rad, vectorised."""
    T = np.asarray(T, float)
    R = T[:, :3, :3]
    r13, r23, r33 = R[:, 0, 2], R[:, 1, 2], R[:, 2, 2]
    cx = T[:, 0, 3] - _C4 * r13
    cy = T[:, 1, 3] - _C4 * r23
    cz = T[:, 2, 3] - _C4 * r33
    with np.errstate(invalid="ignore", divide="ignore"):
        nx1 = np.sqrt(cx * cx + cy * cy - _B * _B) - _A1
        t1a = np.arctan2(cy, cx)
        t1b = np.arctan2(_B, nx1 + _A1)
        th1 = np.stack([t1a - t1b, t1a + t1b - math.pi])
        dz = cz - _C1
        s1_2 = nx1 * nx1 + dz * dz
        nx2 = nx1 + 2 * _A1
        s2_2 = nx2 * nx2 + dz * dz
        c2_2 = _C2 * _C2
        k = 2 * _C2 * math.sqrt(_KAPPA2)
        a_i = np.arccos((s1_2 + c2_2 - _KAPPA2) / (2 * np.sqrt(s1_2) * _C2))
        a_ii = np.arccos((s2_2 + c2_2 - _KAPPA2) / (2 * np.sqrt(s2_2) * _C2))
        b_i = np.arctan2(nx1, dz)
        b_ii = np.arctan2(nx2, dz)
        e_i = np.arccos((s1_2 - c2_2 - _KAPPA2) / k)
        e_ii = np.arccos((s2_2 - c2_2 - _KAPPA2) / k)
    t1 = np.stack([th1[0], th1[0], th1[1], th1[1]], 1)  # (N, 4)
    t2 = np.stack([-a_i + b_i, a_i + b_i, -a_ii - b_ii, a_ii - b_ii], 1)
    t3 = np.stack([e_i, -e_i, e_ii, -e_ii], 1) - _ATAN_A2_C3
    s1, c1 = np.sin(t1), np.cos(t1)
    s23, c23 = np.sin(t2 + t3), np.cos(t2 + t3)
    col = lambda i, j: R[:, i, j][:, None]  # noqa: E731
    m = col(0, 2) * s23 * c1 + col(1, 2) * s23 * s1 + col(2, 2) * c23
    t5 = np.arctan2(np.sqrt(np.maximum(0.0, 1.0 - m * m)), m)
    t4 = np.arctan2(col(1, 2) * c1 - col(0, 2) * s1, col(0, 2) * c23 * c1 + col(1, 2) * c23 * s1 - col(2, 2) * s23)
    t6 = np.arctan2(col(0, 1) * s23 * c1 + col(1, 1) * s23 * s1 + col(2, 1) * c23,
                    -col(0, 0) * s23 * c1 - col(1, 0) * s23 * s1 - col(2, 0) * c23)
    n = T.shape[0]
    out = np.empty((n, 8, 6))
    arm = np.stack([t1, t2, t3], -1)  # (N, 4, 3)
    out[:, 0::2, :3] = arm
    out[:, 1::2, :3] = arm
    out[:, 0::2, 3], out[:, 0::2, 4], out[:, 0::2, 5] = t4, t5, t6
    out[:, 1::2, 3], out[:, 1::2, 4], out[:, 1::2, 5] = t4 + math.pi, -t5, t6 - math.pi
    out += OPW_OFFSETS
    out = (out + math.pi) % (2 * math.pi) - math.pi
    bad = ~np.isfinite(out).all(-1)
    out[bad] = np.nan
    return out


def ik_candidates(T: np.ndarray) -> np.ndarray:
    """Every solution within the joint limits (M, 6), with the +-2 pi copies of joint 6 (range +-400 deg)."""
    sols = ik_all(T)
    sols = sols[np.isfinite(sols).all(1)]
    if sols.size == 0:
        return sols
    copies = [sols]
    for shift in (-2 * math.pi, 2 * math.pi):
        c = sols.copy()
        c[:, 5] += shift
        copies.append(c)
    allq = np.concatenate(copies)
    return allq[np.all((allq >= Q_MIN) & (allq <= Q_MAX), axis=1)]


def ik_nearest(T: np.ndarray, q_now: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray | None:
    """The reachable solution nearest q_now (weighted joint distance), or None if there is none."""
    cand = ik_candidates(T)
    if cand.size == 0:
        return None
    w = np.ones(6) if weights is None else np.asarray(weights, float)
    d = np.sum(w * (cand - np.asarray(q_now, float)) ** 2, axis=1)
    return cand[int(np.argmin(d))]
