"""Key expressions between the deploy executor and a robot driver (DESIGN.md's robot rows).

Everything about one robot lives under ``<prefix>/robot/<robot>/``, so a real Franka driver and
the simulated one are interchangeable by name, and several robots share one bus.
"""

from __future__ import annotations

from dataclasses import dataclass

from orchestrator.bus.keys import chunk


@dataclass(frozen=True)
class RobotKeys:
    robot: str = "panda"
    prefix: str = "mail"

    def __post_init__(self) -> None:
        chunk(self.robot)

    @property
    def base(self) -> str:
        return f"{self.prefix}/robot/{self.robot}"

    @property
    def joint_command(self) -> str:
        """publication, executor → driver: ``JointCommand``"""
        return f"{self.base}/joint_command"

    @property
    def joint_state(self) -> str:
        """publication, driver → executor: ``JointState`` (after each command, and as a heartbeat)"""
        return f"{self.base}/joint_state"

    @property
    def gripper_command(self) -> str:
        """publication, executor → driver: ``GripperCommand``"""
        return f"{self.base}/gripper_command"

    @property
    def gripper_state(self) -> str:
        """publication, driver → executor: ``GripperState`` (when a command completes, and as a heartbeat)"""
        return f"{self.base}/gripper_state"

    @property
    def sim_scene(self) -> str:
        """queryable of a simulated driver: ``SimSceneState`` (object poses for task metrics)"""
        return f"{self.base}/sim/scene"
