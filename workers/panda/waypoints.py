"""One pick-and-place action as the robot's sequence of waypoints.

The policy speaks in the task frame, with the pickers' semantics (grasp at the pick point, let
go at the place point). A parallel gripper has to approach from above, open before it arrives,
and leave upwards, so the action expands to: pre-grasp above the pick point, open, descend,
close, lift, carry at a safe height, descend, release, retreat. The height the TCP travels at is
above both end points (so the carried object clears whatever it passes), and never so low that
the fingertips would scrape the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator

from workers.panda.config import BaseCalibration, GraspConfig
from workers.panda.frames import apply, task_to_base, top_down, transform, wrap_angle

Vec3 = tuple[float, float, float]

#: Waypoint names, in order (error messages and logs use them).
PRE_GRASP, OPEN, DESCEND_PICK, CLOSE, LIFT, CARRY, DESCEND_PLACE, RELEASE, RETREAT = (
    "pre_grasp", "open", "descend_pick", "close", "lift", "carry", "descend_place", "release", "retreat",
)


class PickPlaceAction(BaseModel):
    """One action of a one-picker policy, in the task frame (metres)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pick: Vec3
    place: Vec3

    @field_validator("pick", "place")
    @classmethod
    def _finite(cls, v: Vec3) -> Vec3:
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"{v} is not a finite point")
        return v

    @classmethod
    def from_array(cls, a) -> PickPlaceAction:
        """From ``[pick xyz, place xyz]`` (a one-picker action already in the task frame)."""
        a = np.asarray(a, dtype=float).reshape(-1)
        if a.shape != (6,):
            raise ValueError(f"a one-picker pick-and-place action has 6 numbers, got {a.shape[0]}")
        return cls(pick=tuple(a[:3]), place=tuple(a[3:]))


@dataclass(frozen=True)
class Waypoint:
    name: str
    kind: Literal["move", "gripper"]
    pose: np.ndarray | None = None  # TCP pose in the base frame (moves)
    point: Vec3 | None = None  # the TCP position in the task frame (moves; for messages)
    pace: Literal["transit", "approach"] = "transit"
    width: float = 0.0  # gripper
    mode: Literal["move", "grasp"] = "move"


@dataclass(frozen=True)
class WaypointSet:
    waypoints: list[Waypoint]
    yaw: float  # rad, grasp yaw in the task frame
    notes: list[str] = field(default_factory=list)


def yaw_preference(action: PickPlaceAction, cal: BaseCalibration, cfg: GraspConfig) -> list[float]:
    """The candidate yaws (rad, task frame), the most natural for the arm first.

    The Panda's home hand points its x axis away from the base; turning the base joint towards
    a point keeps the wrist mid-range, so a yaw close to the bearing of pick and place from the
    base leaves joint 7 the most room. Ties keep the configured order.
    """
    T = task_to_base(cal)
    bearings = [math.atan2(p[1], p[0]) for p in (apply(T, action.pick), apply(T, action.place))]

    def cost(yaw_deg: float) -> float:
        y = math.radians(yaw_deg) - cal.yaw
        return sum(abs(wrap_angle(y - b)) for b in bearings)

    order = sorted(range(len(cfg.yaw_candidates_deg)), key=lambda i: (round(cost(cfg.yaw_candidates_deg[i]), 9), i))
    return [math.radians(cfg.yaw_candidates_deg[i]) for i in order]


def action_waypoints(action: PickPlaceAction, cal: BaseCalibration, cfg: GraspConfig, yaw: float) -> WaypointSet:
    """The waypoints of ``action`` with a top-down grasp at ``yaw`` (rad, task frame)."""
    notes: list[str] = []

    def tcp_point(p: Vec3, what: str) -> np.ndarray:
        z = p[2] + cfg.tcp_z_offset
        if z < cfg.min_tcp_z:
            notes.append(f"{what} z {z:.3f} m raised to the table clearance {cfg.min_tcp_z:.3f} m")
            z = cfg.min_tcp_z
        return np.array([p[0], p[1], z])

    pick = tcp_point(action.pick, "pick")
    place = tcp_point(action.place, "place")
    if cfg.place_not_below_pick and place[2] < pick[2]:
        notes.append(f"place z {place[2]:.3f} m raised to the pick's {pick[2]:.3f} m (the held object sets down)")
        place[2] = pick[2]
    safe_z = max(max(pick[2], place[2]) + cfg.clearance, cfg.min_safe_z)
    above_pick = np.array([pick[0], pick[1], safe_z])
    above_place = np.array([place[0], place[1], safe_z])

    T_bt = task_to_base(cal)
    R = T_bt[:3, :3] @ top_down(yaw)

    def move(name: str, p_task: np.ndarray, pace: Literal["transit", "approach"]) -> Waypoint:
        return Waypoint(name, "move", pose=transform(R, apply(T_bt, p_task)), point=tuple(float(x) for x in p_task), pace=pace)

    def grip(name: str, width: float, mode: Literal["move", "grasp"]) -> Waypoint:
        return Waypoint(name, "gripper", width=width, mode=mode)

    wps = [
        move(PRE_GRASP, above_pick, "transit"),
        grip(OPEN, cfg.open_width, "move"),
        move(DESCEND_PICK, pick, "approach"),
        grip(CLOSE, 0.0, "grasp"),
        move(LIFT, above_pick, "approach"),
        move(CARRY, above_place, "transit"),
        move(DESCEND_PLACE, place, "approach"),
        grip(RELEASE, cfg.open_width, "move"),
        move(RETREAT, above_place, "approach"),
    ]
    return WaypointSet(wps, yaw, notes)

