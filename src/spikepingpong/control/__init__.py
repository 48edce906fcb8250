"""Arm control: IRB 120 kinematics, strike planning, the safety layer, the simulated arm and EGM."""

from spikepingpong.control.arm import (
    EGM_PERIOD,
    Arm,
    ArmState,
    JointCommand,
    SafetyConfig,
    SafetyLayer,
    ServoConfig,
    ServoModel,
    SimulatedArm,
)
from spikepingpong.control.ik import ik_all, ik_all_batch, ik_candidates, ik_nearest
from spikepingpong.control.kinematics import Q_MAX, Q_MIN, QD_MAX, RobotMount, fk_paddle, fk_tool0, jacobian
from spikepingpong.control.strike import (
    DEFAULT_STROKE_DEG,
    READY_Q,
    StrikeConfig,
    StrikeInfeasible,
    StrikePlan,
    Unreachable,
    contact_pose,
    plan_strike,
    swing_duration,
)

__all__ = [
    "DEFAULT_STROKE_DEG", "EGM_PERIOD", "QD_MAX", "Q_MAX", "Q_MIN", "READY_Q", "Arm", "ArmState", "JointCommand",
    "RobotMount", "SafetyConfig", "SafetyLayer", "ServoConfig", "ServoModel", "SimulatedArm", "StrikeConfig",
    "StrikeInfeasible", "StrikePlan", "Unreachable", "contact_pose", "fk_paddle", "fk_tool0", "ik_all",
    "ik_all_batch", "ik_candidates", "ik_nearest", "jacobian", "plan_strike", "swing_duration",
]
