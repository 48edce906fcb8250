"""An MJCF model of the IRB 120 with its paddle, built from the same constants as the kinematics, so
MuJoCo can render the arm and cross-check our forward kinematics. Simple shapes: capsules for the
links, a disc for the blade. Optionally the table, the net and the floor (world frame, DESIGN §2).
"""

from __future__ import annotations

import math

import numpy as np

from spikepingpong import constants as C
from spikepingpong.control.kinematics import (
    JOINT_AXES,
    JOINT_ORIGINS,
    P_TOOL0_PADDLE,
    PADDLE_OFFSET_M,
    Q_MAX,
    Q_MIN,
    R_LINK6_TOOL0,
    R_TOOL0_PADDLE,
    RobotMount,
)


def _quat(R: np.ndarray) -> str:
    """MuJoCo quaternion (w x y z) of a rotation matrix."""
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    if w > 1e-6:
        x = (R[2, 1] - R[1, 2]) / (4 * w)
        y = (R[0, 2] - R[2, 0]) / (4 * w)
        z = (R[1, 0] - R[0, 1]) / (4 * w)
    else:  # a half turn: pick the largest diagonal
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(max(0.0, 1 + R[i, i] - R[j, j] - R[k, k])) * 2
        v = [0.0, 0.0, 0.0]
        v[i] = s / 4
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        w = (R[k, j] - R[j, k]) / s
        x, y, z = v
    return f"{w:.12g} {x:.12g} {y:.12g} {z:.12g}"


def _vec(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def arm_mjcf(mount: RobotMount | None = None, scene: bool = True) -> str:
    """The MJCF text of the arm (joints j1..j6, site 'paddle' at the face centre) and, if scene, the table."""
    mount = mount or RobotMount()
    body = ""
    close = ""
    for i in range(6):
        nxt = JOINT_ORIGINS[i + 1] if i < 5 else np.array([0.06, 0.0, 0.0])
        lo, hi = math.degrees(Q_MIN[i]), math.degrees(Q_MAX[i])
        body += (f'<body name="link{i + 1}" pos="{_vec(JOINT_ORIGINS[i])}">'
                 f'<joint name="j{i + 1}" axis="{_vec(JOINT_AXES[i])}" range="{lo:.6g} {hi:.6g}" limited="true"/>'
                 f'<geom type="capsule" fromto="0 0 0 {_vec(nxt)}" size="0.035" rgba="0.85 0.45 0.1 1"/>')
        close += "</body>"
    pr = R_LINK6_TOOL0 @ R_TOOL0_PADDLE
    pp = R_LINK6_TOOL0 @ P_TOOL0_PADDLE
    handle_end = R_LINK6_TOOL0 @ np.array([0.0, 0.0, PADDLE_OFFSET_M - C.PADDLE_RADIUS])
    body += (f'<body name="tool0" quat="{_quat(R_LINK6_TOOL0)}"><site name="tool0" size="0.005"/></body>'
             f'<geom type="capsule" fromto="0 0 0 {_vec(handle_end)}" size="0.012" rgba="0.5 0.3 0.15 1"/>'
             f'<body name="paddle" pos="{_vec(pp)}" quat="{_quat(pr)}">'
             f'<site name="paddle" size="0.004"/>'
             f'<geom name="blade" type="cylinder" size="{C.PADDLE_RADIUS} 0.004" rgba="0.255 0.122 0.122 1"/>'
             f'</body>')
    base = (f'<body name="base" pos="{_vec(mount.position)}" euler="0 0 {mount.yaw}">'
            f'<geom type="cylinder" size="0.09 0.05" pos="0 0 0.05" rgba="0.7 0.7 0.7 1"/>{body}{close}</body>')
    world = base
    if scene:
        hw, hl = C.HALF_WIDTH, C.HALF_LENGTH
        world = (f'<geom name="floor" type="plane" pos="0 0 {C.FLOOR_Z}" size="6 6 0.1" rgba="0.35 0.35 0.38 1"/>'
                 f'<geom name="table" type="box" pos="0 0 -0.015" size="{hw} {hl} 0.015" rgba="0.05 0.25 0.5 1"/>'
                 f'<geom name="net" type="box" pos="0 0 {C.NET_HEIGHT / 2}" size="{C.NET_HALF_LENGTH} 0.002 '
                 f'{C.NET_HEIGHT / 2}" rgba="0.9 0.9 0.9 0.6"/>' + base)
    return ('<mujoco model="spikepingpong_irb120"><compiler angle="radian"/>'
            '<option gravity="0 0 -9.81"/>'
            f'<worldbody><light pos="0 0 3" dir="0 0 -1"/>{world}</worldbody></mujoco>')
