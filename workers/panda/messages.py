"""What the executor and a robot driver say to each other on the bus, as pydantic models.

Same rules as the orchestrator's messages (``orchestrator.bus.messages``): whatever arrives is
validated, and a malformed message becomes a ``BadMessage`` the receiver logs and drops.

Commands carry the executor's ``source`` id and a sequence number; states echo the last command
they applied (``command_source``, ``command_seq``). That is how a lockstep executor knows its
command was carried out, and how a restarted executor is never fooled by the echo of a previous
one's commands.
"""

from __future__ import annotations

import math
import time
from typing import Literal

from pydantic import Field, field_validator, model_validator

from orchestrator.bus.messages import BadMessage, Identifier, Message

__all__ = [
    "BadMessage", "JointCommand", "JointState", "GripperCommand", "GripperState", "ObjectPose", "SimSceneState",
    "check_dof",
]


def _finite(values: list[float]) -> list[float]:
    if not all(math.isfinite(v) for v in values):
        raise ValueError("every value must be finite")
    return values


class JointCommand(Message):
    """Reach ``positions`` (rad) ``duration_s`` from now, moving at ``velocities`` (rad/s) meanwhile."""

    robot: str = Identifier
    source: str = Identifier
    seq: int = Field(ge=0)
    stamp: float = Field(default_factory=time.time)
    positions: list[float] = Field(min_length=1, max_length=64)
    velocities: list[float] = Field(min_length=1, max_length=64)
    duration_s: float = Field(gt=0, le=10.0)

    @field_validator("positions", "velocities")
    @classmethod
    def _finite_values(cls, v: list[float]) -> list[float]:
        return _finite(v)

    @model_validator(mode="after")
    def _same_length(self) -> JointCommand:
        if len(self.positions) != len(self.velocities):
            raise ValueError(f"{len(self.positions)} positions but {len(self.velocities)} velocities")
        return self


class JointState(Message):
    robot: str = Identifier
    seq: int = Field(ge=0)
    stamp: float = Field(default_factory=time.time)
    names: list[str] = Field(min_length=1, max_length=64)
    positions: list[float] = Field(min_length=1, max_length=64)
    velocities: list[float] = Field(min_length=1, max_length=64)
    command_source: str | None = None
    command_seq: int | None = None
    sim_time: float | None = Field(None, description="s of simulated time (simulated drivers only)")

    @field_validator("positions", "velocities")
    @classmethod
    def _finite_values(cls, v: list[float]) -> list[float]:
        return _finite(v)

    @model_validator(mode="after")
    def _same_length(self) -> JointState:
        if not len(self.names) == len(self.positions) == len(self.velocities):
            raise ValueError(f"{len(self.names)} names, {len(self.positions)} positions, {len(self.velocities)} velocities")
        return self


class GripperCommand(Message):
    """``move``: go to ``width`` (m between the fingertips). ``grasp``: close towards ``width``
    with at most ``force`` N per finger, stopping on whatever is in between."""

    robot: str = Identifier
    source: str = Identifier
    seq: int = Field(ge=0)
    stamp: float = Field(default_factory=time.time)
    mode: Literal["move", "grasp"]
    width: float = Field(ge=0, le=0.2)
    speed: float = Field(gt=0, le=1.0)
    force: float = Field(gt=0, le=200.0)


class GripperState(Message):
    robot: str = Identifier
    seq: int = Field(ge=0)
    stamp: float = Field(default_factory=time.time)
    width: float = Field(ge=-0.01, le=0.2)
    moving: bool
    grasped: bool = Field(description="the last grasp stopped on something (fingers not closed)")
    command_source: str | None = None
    command_seq: int | None = None
    ok: bool = True
    error: str = ""


class ObjectPose(Message):
    name: str
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = Field(description="w, x, y, z")


class SimSceneState(Message):
    """Answer of a simulated driver's scene queryable: where the objects are (task frame)."""

    robot: str = Identifier
    sim_time: float
    objects: list[ObjectPose]


def check_dof(msg: JointState | JointCommand, dof: int) -> None:
    """A receiver's own check: the message is for a robot with ``dof`` joints."""
    if len(msg.positions) != dof:
        raise BadMessage(f"{type(msg).__name__}: {len(msg.positions)} joints, expected {dof}")
