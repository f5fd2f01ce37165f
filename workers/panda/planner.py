"""From a pick-and-place action to a checked, time-parameterized plan (no robot involved).

Planning happens whole before anything moves: a plan either reaches every waypoint within
tolerance, inside the joint and velocity limits, or it raises and nothing is sent. The grasp yaw
is the one free choice (a parallel gripper over a cube, or over cloth, grasps as well at 0° as
at 90°); the candidates are tried from the most natural for the arm, and the first whose
waypoints the arm can all reach wins. Only when none can is the action unreachable, and the error
reports the attempt that came furthest.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from workers.panda.config import PlannerConfig
from workers.panda.errors import UnreachableError
from workers.panda.frames import base_to_task
from workers.panda.ik import PandaKinematics
from workers.panda.trajectory import ArmMotion, GripperMotion, check_limits, joint_move, track_line
from workers.panda.waypoints import PickPlaceAction, Waypoint, action_waypoints, yaw_preference

Step = ArmMotion | GripperMotion


@dataclass
class ActionPlan:
    index: int | None  # the action's index in its episode (None: a move of the executor's own)
    action: PickPlaceAction | None
    yaw_deg: float
    steps: list[Step]
    waypoints: list[Waypoint]
    q_start: np.ndarray
    q_end: np.ndarray
    planning_s: float
    joint_margin: float  # rad, closest approach to a joint limit (URDF range)
    velocity_ratio: float  # largest joint speed as a fraction of the planner's limit
    notes: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Arm motion time (gripper motions take whatever the driver needs on top)."""
        return sum(s.duration_s for s in self.steps if isinstance(s, ArmMotion))

    def joint_samples(self) -> np.ndarray:
        """Every commanded arm sample in order, (N, 7)."""
        arms = [s.q for s in self.steps if isinstance(s, ArmMotion)]
        return np.vstack(arms) if arms else np.empty((0, len(self.q_start)))


class ActionPlanner:
    def __init__(self, cfg: PlannerConfig = PlannerConfig(), kinematics: PandaKinematics | None = None):
        self.cfg = cfg
        self.kin = kinematics or PandaKinematics(cfg.model, cfg.ik)

    @property
    def home(self) -> np.ndarray:
        return np.asarray(self.cfg.model.home, dtype=float)

    def tcp_in_task(self, q: np.ndarray) -> np.ndarray:
        """TCP pose in the task frame at joint angles ``q`` (for logs and checks)."""
        return base_to_task(self.cfg.calibration) @ self.kin.fk(q)

    def plan(self, action: PickPlaceAction, q_start: np.ndarray, index: int = 0) -> ActionPlan:
        """Plan ``action`` from joint angles ``q_start``; ``UnreachableError`` when no yaw works."""
        t0 = time.perf_counter()
        q_start = np.asarray(q_start, dtype=float)
        attempts: list[tuple[int, UnreachableError]] = []
        yaws = yaw_preference(action, self.cfg.calibration, self.cfg.grasp)
        for yaw in yaws:
            wset = action_waypoints(action, self.cfg.calibration, self.cfg.grasp, yaw)
            try:
                steps, margin, ratio = self._follow(wset.waypoints, q_start, index)
            except UnreachableError as e:
                reached = [w.name for w in wset.waypoints].index(e.waypoint) if e.waypoint else -1
                attempts.append((reached, e))
                continue
            notes = list(wset.notes)
            if attempts:
                notes.append(f"grasp yaw {math.degrees(yaw):g}° after {len(attempts)} unreachable yaw(s)")
            return ActionPlan(index, action, math.degrees(yaw), steps, wset.waypoints, q_start, self.kin.q,
                              time.perf_counter() - t0, margin, ratio, notes)
        furthest = max(attempts, key=lambda a: a[0])[1]
        tried = ", ".join(f"{math.degrees(y):g}°" for y in yaws)
        raise UnreachableError(
            f"{furthest.reason} (grasp yaws tried: {tried})",
            action=index, waypoint=furthest.waypoint, target=furthest.target,
            position_error=furthest.position_error, orientation_error_deg=furthest.orientation_error_deg,
        ) from furthest

    def plan_joints(self, q_goal: np.ndarray, q_start: np.ndarray, name: str = "home", index: int | None = None) -> ActionPlan:
        """A joint-space move (e.g. home between episodes), checked like any plan."""
        t0 = time.perf_counter()
        q_start = np.asarray(q_start, dtype=float)
        q_goal = np.asarray(q_goal, dtype=float)
        self.kin.set_q(q_start)
        motion = joint_move(self.kin, q_goal, self.cfg.motion, name)
        margin, ratio = check_limits(q_start, motion, self.kin.limits, index)
        return ActionPlan(index, None, float("nan"), [motion], [], q_start, q_goal,
                          time.perf_counter() - t0, margin, ratio)

    def check_reachable(self, waypoints: list[Waypoint], q_start: np.ndarray, index: int) -> None:
        """Solve each waypoint on its own, seeded from the one before: a quick, clear verdict on a
        target out of reach, before any time is spent following lines towards it."""
        q = q_start
        for wp in waypoints:
            if wp.kind != "move":
                continue
            res = self.kin.solve(wp.pose, q)
            if not res.converged:
                p = wp.point
                raise UnreachableError(
                    f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) in the task frame is not reachable: the closest reach is "
                    f"{res.position_error * 1e3:.1f} mm / {res.orientation_error_deg:.2f}° away (tolerance "
                    f"{self.cfg.ik.position_tolerance * 1e3:g} mm / {self.cfg.ik.orientation_tolerance_deg:g}°)",
                    action=index, waypoint=wp.name, target=p,
                    position_error=res.position_error, orientation_error_deg=res.orientation_error_deg,
                )
            q = res.q

    def _follow(self, waypoints: list[Waypoint], q_start: np.ndarray, index: int) -> tuple[list[Step], float, float]:
        self.check_reachable(waypoints, q_start, index)
        self.kin.set_q(q_start)
        motion_cfg, ik_cfg, grasp = self.cfg.motion, self.cfg.ik, self.cfg.grasp
        steps: list[Step] = []
        q_prev = q_start
        margin, ratio = math.inf, 0.0
        for wp in waypoints:
            if wp.kind == "gripper":
                steps.append(GripperMotion(wp.name, wp.width, wp.mode, grasp.grasp_force, grasp.gripper_speed))
                continue
            speed = motion_cfg.transit_speed if wp.pace == "transit" else motion_cfg.approach_speed
            arm = track_line(self.kin, wp.pose, speed, motion_cfg, ik_cfg, wp.name, index, point=wp.point)
            m, r = check_limits(q_prev, arm, self.kin.limits, index)
            margin, ratio = min(margin, m), max(ratio, r)
            steps.append(arm)
            q_prev = arm.q[-1]
        return steps, margin, ratio

