"""Symbolic mechanics of the walkers (Section 2): energies -> M(q), h(q, dq), B; impact map;
and the robot registry (:mod:`rimless.model.registry`)."""

from rimless.model.mechanics import WalkerModel
from rimless.model.registry import (
    ROBOTS,
    RobotInfo,
    RobotModel,
    Skeleton,
    build_model,
    leg_skeleton,
    register_robot,
    robot_info,
)

__all__ = ["ROBOTS", "RobotInfo", "RobotModel", "Skeleton", "WalkerModel", "build_model",
           "leg_skeleton", "register_robot", "robot_info"]
