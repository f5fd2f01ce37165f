"""Inverse kinematics of the Panda arm with placo: a frame task on the TCP, the base fixed.

Two uses of the same solver. ``solve`` is a standalone pose solve (iterate until converged, each
step bounded by ``static_step_s`` of joint velocity): reachability checks, tests. ``step`` advances one
control tick towards a moving target with the joint velocity limits on, each solver step limited
to its share of the tick, so a trajectory made of steps respects the velocity limits by
construction. placo ends at the closest reach without raising when a target is out of reach,
so every result carries its achieved pose error and callers compare it to the tolerances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workers.panda.config import IKConfig, PandaModelConfig
from workers.panda.errors import UnreachableError
from workers.panda.frames import pose_error
from workers.panda.model import JointLimits, import_placo, joint_limits, load_placo_robot


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    position_error: float
    orientation_error_deg: float
    iterations: int
    converged: bool


class PandaKinematics:
    """The placo robot and solver of one Panda; not thread-safe (one per planner)."""

    def __init__(self, model: PandaModelConfig = PandaModelConfig(), ik: IKConfig = IKConfig()):
        placo = import_placo()
        self.model_cfg = model
        self.cfg = ik
        self.robot = load_placo_robot(model)
        self.limits: JointLimits = joint_limits(self.robot, model)
        for name, lo, hi, v in zip(model.arm_joints, self.limits.lower, self.limits.upper, self.limits.velocity):
            self.robot.set_joint_limits(name, float(lo), float(hi))
            self.robot.set_velocity_limit(name, float(v))
        self._q_index = np.array([self.robot.get_joint_offset(j) for j in model.arm_joints])

        solver = placo.KinematicsSolver(self.robot)
        solver.mask_fbase(True)
        for finger in model.finger_joints:
            solver.mask_dof(finger)  # the gripper is commanded on its own, never by the IK
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        self.set_q(np.asarray(model.home))
        self._frame = solver.add_frame_task(model.tcp_frame, self.fk())
        self._frame.configure("tcp", "soft", ik.position_weight, ik.orientation_weight)
        posture = solver.add_joints_task()
        posture.set_joints({j: float(v) for j, v in zip(model.arm_joints, model.home)})
        posture.configure("posture", "soft", ik.posture_weight)
        if ik.regularization > 0:
            solver.add_regularization_task(ik.regularization)
        self.solver = solver

    @property
    def q(self) -> np.ndarray:
        return np.array(self.robot.state.q[self._q_index])

    def set_q(self, q: np.ndarray) -> None:
        state_q = self.robot.state.q
        state_q[self._q_index] = np.asarray(q, dtype=float)
        self.robot.state.q = state_q
        self.robot.update_kinematics()

    def fk(self, q: np.ndarray | None = None) -> np.ndarray:
        """TCP pose in the base frame (at ``q``, or at the current state)."""
        if q is not None:
            self.set_q(q)
        return np.array(self.robot.get_T_world_frame(self.model_cfg.tcp_frame))

    def _iterate(self, T_target: np.ndarray, dt: float, iterations: int) -> None:
        self._frame.T_world_frame = T_target
        self.solver.dt = dt
        for _ in range(iterations):
            self.solver.solve(True)
            self.robot.update_kinematics()

    def error(self, T_target: np.ndarray) -> tuple[float, float]:
        return pose_error(self.fk(), T_target)

    def within(self, err: tuple[float, float]) -> bool:
        """Whether a (position, orientation) error counts as having reached the pose."""
        return err[0] <= self.cfg.position_tolerance and err[1] <= self.cfg.orientation_tolerance_deg

    def solve(self, T_target: np.ndarray, q_seed: np.ndarray | None = None) -> IKResult:
        """Iterate from ``q_seed`` (default: the current state) until within tolerance or stuck."""
        if q_seed is not None:
            self.set_q(q_seed)
        self._frame.T_world_frame = T_target
        self.solver.dt = self.cfg.static_step_s
        err = self.error(T_target)
        it = 0
        while it < self.cfg.max_iterations and not self._tight(err):
            q_before = self.q
            self.solver.solve(True)
            self.robot.update_kinematics()
            it += 1
            err = self.error(T_target)
            if np.max(np.abs(self.q - q_before)) < 1e-10:
                break  # no progress: the closest reach
        return IKResult(self.q, err[0], err[1], it, self.within(err))

    def _tight(self, err: tuple[float, float]) -> bool:
        # Converge well inside the tolerance so a reported reach is not a borderline one.
        return err[0] <= 0.1 * self.cfg.position_tolerance and err[1] <= 0.1 * self.cfg.orientation_tolerance_deg

    def reach(self, T_target: np.ndarray, q_seed: np.ndarray | None = None) -> np.ndarray:
        """Joint angles placing the TCP at ``T_target`` (base frame), or ``UnreachableError``."""
        res = self.solve(T_target, q_seed)
        if not res.converged:
            raise UnreachableError(
                f"pose at {_fmt(T_target[:3, 3])} (base frame) is not reachable: the closest reach is "
                f"{res.position_error * 1e3:.1f} mm / {res.orientation_error_deg:.2f}° away "
                f"(tolerance {self.cfg.position_tolerance * 1e3:g} mm / {self.cfg.orientation_tolerance_deg:g}°)",
                target=tuple(float(x) for x in T_target[:3, 3]),
                position_error=res.position_error,
                orientation_error_deg=res.orientation_error_deg,
            )
        return res.q

    def step(self, T_target: np.ndarray, tick_s: float) -> np.ndarray:
        """One control tick towards ``T_target`` from the current state, velocity-limited."""
        n = self.cfg.iterations_per_tick
        self._iterate(T_target, tick_s / n, n)
        return self.q


def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(x):.3f}" for x in p) + ")"

