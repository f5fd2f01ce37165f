"""The Franka Panda executor of the deploy stage, and a simulated Panda driver.

A policy's pick-and-place action (task frame) becomes waypoints (``waypoints``), a checked
joint trajectory from placo IK (``ik``, ``trajectory``, ``planner``), and joint and gripper
commands on the bus (``messages``, ``keys``, ``executor``). ``sim_driver`` answers those commands
with a MuJoCo Panda built from the same URDF (``sim_scene``). See README.md in this folder.
"""

from workers.panda.config import (
    BaseCalibration,
    DriverLinkConfig,
    ExecutorConfig,
    GraspConfig,
    IKConfig,
    MotionConfig,
    PandaModelConfig,
    PlannerConfig,
    SimArmConfig,
    SimDriverConfig,
    SimObject,
    SimPhysicsConfig,
)
from workers.panda.errors import DriverError, DriverTimeout, ExecutorStopped, LimitError, PandaError, UnreachableError
from workers.panda.keys import RobotKeys
from workers.panda.waypoints import PickPlaceAction

__all__ = [
    "BaseCalibration", "DriverLinkConfig", "ExecutorConfig", "GraspConfig", "IKConfig", "MotionConfig",
    "PandaModelConfig", "PlannerConfig", "SimArmConfig", "SimDriverConfig", "SimObject", "SimPhysicsConfig",
    "DriverError", "DriverTimeout", "ExecutorStopped", "LimitError", "PandaError", "UnreachableError",
    "RobotKeys", "PickPlaceAction",
]
