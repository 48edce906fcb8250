"""ABB IRB 120 kinematics: forward kinematics from the published joint origins, the closed-form OPW
inverse kinematics (all 8 branches), the geometric Jacobian, and the paddle tool.

Sources: joint origins, axes and limits from ros-industrial/abb_experimental
``irb120_3_58_macro.xacro`` (DESIGN §7); speeds from ABB's IRB 120 product specification; the OPW
parameters and the closed form from Brandstötter, Angerer and Hofbaur (2014), "An analytical solution
of the inverse kinematics problem of industrial serial manipulators with an ortho-parallel basis and
a spherical wrist".

Frames: the robot base (z up, x forward), the flange `tool0` (z out of the flange), and the paddle
(origin at the face centre, z the face normal, x and y right and up as seen looking at the face).
Angles in radians inside; degrees only where the EGM wire and the paper's strokes use them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from spikepingpong import constants as C
from spikepingpong._jit import njit
from spikepingpong.geometry import rot, transform

# --- IRB 120-3/0.58 ------------------------------------------------------------------------------
# Joint origins (m) in the previous link's frame, and joint axes (irb120_3_58_macro.xacro).
JOINT_ORIGINS = np.array([
    [0.0, 0.0, 0.0],
    [0.0, 0.0, 0.290],
    [0.0, 0.0, 0.270],
    [0.0, 0.0, 0.070],
    [0.302, 0.0, 0.0],
    [0.072, 0.0, 0.0],
])
JOINT_AXES = np.array([[0, 0, 1], [0, 1, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]], dtype=float)
Q_MIN = np.radians([-165.0, -110.0, -110.0, -160.0, -120.0, -400.0])
Q_MAX = np.radians([165.0, 110.0, 70.0, 160.0, 120.0, 400.0])
QD_MAX = np.radians([250.0, 250.0, 250.0, 320.0, 320.0, 420.0])  # rad/s, ABB product specification
# rad/s^2: ABB publishes no joint accelerations for the IRB 120. These are assumed, and are what the
# safety gate enforces; the strike planner plans at 2/3 of them (strike.StrikeConfig), so that its
# re-plans and the 4 ms sampling of its trajectories never reach the gate's bound.
QDD_MAX = np.array([60.0, 60.0, 75.0, 105.0, 105.0, 150.0])
# tool0 = link 6 turned +90 deg about y, so that its z axis points out of the flange (xacro).
R_LINK6_TOOL0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

# OPW parameters of the IRB 120 (DESIGN §7): a1, a2, b, c1, c2, c3, c4 (m), and joint offsets.
OPW = {"a1": 0.0, "a2": -0.070, "b": 0.0, "c1": 0.290, "c2": 0.270, "c3": 0.302, "c4": 0.072}
OPW_OFFSETS = np.array([0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0])

# --- The paddle on the flange --------------------------------------------------------------------
# A standard 150 mm blade whose centre sits 0.15 m out along the flange axis. The striking face's
# normal (paddle z) is the flange's -x axis: the flange's x points down at the zero pose, so with the
# wrist bent down the face looks forward and up. Paddle y runs from the blade towards the flange
# (-z of tool0: "up" when the blade hangs below the flange, as at the reference pose) and x = y x z.
PADDLE_OFFSET_M = 0.15
R_TOOL0_PADDLE = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: x_p, y_p, z_p
P_TOOL0_PADDLE = np.array([0.0, 0.0, PADDLE_OFFSET_M])


# The reference contact: a ball met at the centre of the hitting plane, 0.20 m above the table, by
# the centre of the paper's stroke distribution (axes 3, 5, 6 = 15, 60, 0 deg) with the shoulder
# pulled back 10 deg. The default mount puts the paddle exactly there in that pose.
REFERENCE_HIT = np.array([0.0, C.HITTING_PLANE_Y, 0.20])
Q_REFERENCE = np.radians([0.0, -10.0, 15.0, 0.0, 60.0, 0.0])
_YAW = math.pi / 2  # the base's x axis towards the table (+y)


def _reference_mount_position() -> tuple[float, float, float]:
    T = np.eye(4)
    for i in range(6):
        T = T @ transform(rot(JOINT_AXES[i], float(Q_REFERENCE[i])), JOINT_ORIGINS[i])
    p_base = (T @ transform(R_LINK6_TOOL0, np.zeros(3)) @ transform(R_TOOL0_PADDLE, P_TOOL0_PADDLE))[:3, 3]
    p = REFERENCE_HIT - rot(np.array([0.0, 0.0, 1.0]), _YAW) @ p_base
    return (float(p[0]), float(p[1]), float(p[2]))


@dataclass(frozen=True)
class RobotMount:
    """Where the robot base stands in the world (table) frame: position (m) and yaw (rad) about z.

    The default stands the base on the table's centre line behind the robot's end, its x axis towards
    the table, placed so that the reference pose puts the paddle on REFERENCE_HIT (about 0.35 m
    behind the hitting plane y = -1.57 m and 0.2 m below the table surface).
    """

    position: tuple[float, float, float] = _reference_mount_position()
    yaw: float = _YAW

    @property
    def T_world_base(self) -> np.ndarray:
        return self._T_world_base.copy()  # a copy: the caller may write into it

    @functools.cached_property
    def _T_world_base(self) -> np.ndarray:
        # made once per mount (the mount is frozen; the simulator's forward kinematics ask twice a millisecond),
        # read-only: every mount that shares it (a copy, an unpickled one) reads the same
        T = transform(rot(np.array([0.0, 0.0, 1.0]), self.yaw), np.asarray(self.position, float))
        T.flags.writeable = False
        return T


def check_joints(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 6:
        raise ValueError(f"joint vector: expected 6 values, got shape {q.shape}")
    return q


@njit(cache=True)
def _fk_kernel(q: np.ndarray, axes: np.ndarray, origins: np.ndarray, R_tool: np.ndarray, out: np.ndarray) -> None:
    """out (7, 4, 4): the base-frame transforms of joints 1..6 and of tool0 for joints q (6,) rad: each joint
    T_i = T_{i-1} [Rodrigues(axis_i, q_i) | origin_i], then tool0 = T_6 [R_tool | 0]; the operations of
    `geometry.rot` and `transform` in the same order, compiled (the simulator asks for the paddle's pose
    twice a millisecond)."""
    R = np.eye(3)
    p = np.zeros(3)
    Ri = np.empty((3, 3))
    for i in range(6):
        x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
        c, s = math.cos(q[i]), math.sin(q[i])
        t = 1.0 - c
        Ri[0, 0], Ri[0, 1], Ri[0, 2] = c + x * x * t, x * y * t - z * s, x * z * t + y * s
        Ri[1, 0], Ri[1, 1], Ri[1, 2] = y * x * t + z * s, c + y * y * t, y * z * t - x * s
        Ri[2, 0], Ri[2, 1], Ri[2, 2] = z * x * t - y * s, z * y * t + x * s, c + z * z * t
        p = R @ origins[i] + p
        R = R @ Ri
        out[i, :3, :3] = R
        out[i, :3, 3] = p
        out[i, 3, :3] = 0.0
        out[i, 3, 3] = 1.0
    out[6, :3, :3] = R @ R_tool
    out[6, :3, 3] = p
    out[6, 3, :3] = 0.0
    out[6, 3, 3] = 1.0


def _fk_array(q: np.ndarray) -> np.ndarray:
    """(7, 4, 4): fk_frames as one array."""
    out = np.empty((7, 4, 4))
    _fk_kernel(check_joints(q), JOINT_AXES, JOINT_ORIGINS, R_LINK6_TOOL0, out)
    return out


def fk_frames(q: np.ndarray) -> list[np.ndarray]:
    """Base-frame 4x4 transforms of joints 1..6 (after their rotation) and of tool0; q (6,) rad."""
    return list(_fk_array(q))


def fk_tool0(q: np.ndarray) -> np.ndarray:
    """T_base_tool0 (4x4) for joints q (6,) rad."""
    return _fk_array(q)[6]


T_TOOL0_PADDLE = transform(R_TOOL0_PADDLE, P_TOOL0_PADDLE)


def fk_paddle(q: np.ndarray, mount: RobotMount | None = None) -> np.ndarray:
    """T_world_paddle (or T_base_paddle when mount is None) for joints q (6,) rad."""
    T = fk_tool0(q) @ T_TOOL0_PADDLE
    return T if mount is None else mount._T_world_base @ T


@njit(cache=True)
def _jacobian_kernel(frames: np.ndarray, axes: np.ndarray, p: np.ndarray, J: np.ndarray) -> None:
    for i in range(6):
        # joint i's axis and origin: its own frame (the rotation about its axis leaves the axis fixed)
        z = np.zeros(3)
        for row in range(3):
            for k in range(3):
                z[row] += frames[i, row, k] * axes[i, k]
        r = p - frames[i, :3, 3]
        J[0, i] = z[1] * r[2] - z[2] * r[1]
        J[1, i] = z[2] * r[0] - z[0] * r[2]
        J[2, i] = z[0] * r[1] - z[1] * r[0]
        J[3:, i] = z


def jacobian(q: np.ndarray, tool: np.ndarray | None = None) -> np.ndarray:
    """Geometric Jacobian (6, 6) in the base frame: rows (linear m/rad; angular rad/rad) of the point
    tool0 @ tool (default: tool0 itself). Column i is (z_i x (p - o_i), z_i)."""
    frames = _fk_array(q)
    p = frames[6, :3, 3] if tool is None else (frames[6] @ tool)[:3, 3]
    J = np.empty((6, 6))
    _jacobian_kernel(frames, JOINT_AXES, np.ascontiguousarray(p), J)
    return J


def link_segments(q: np.ndarray, mount: RobotMount) -> list[tuple[np.ndarray, np.ndarray]]:
    """World segments (start, end) m of the arm's links from the base to the flange, for drawing."""
    T_wb = mount.T_world_base
    pts = [T_wb[:3, 3]] + [(T_wb @ T)[:3, 3] for T in fk_frames(q)]
    return [(pts[i], pts[i + 1]) for i in range(len(pts) - 1) if np.linalg.norm(pts[i + 1] - pts[i]) > 1e-9]
