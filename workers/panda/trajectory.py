"""Time-parameterized joint trajectories: straight TCP lines, sampled at the control rate.

Each move is a straight line (position) and a geodesic (rotation) from the current TCP pose to
the waypoint, timed with a trapezoidal speed profile, and followed tick by tick with the
velocity-limited IK step. The joint trajectory is what the IK did, so it respects the joint and
velocity limits by construction; it is still checked sample by sample before anything is sent,
together with how far the TCP strayed from the line and how close it got to the waypoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from workers.panda.config import IKConfig, MotionConfig
from workers.panda.errors import LimitError, UnreachableError
from workers.panda.frames import Line, pose_error, rotation_angle
from workers.panda.ik import PandaKinematics
from workers.panda.model import JointLimits

#: The profile's shape (accelerate for a quarter of the time, cruise half, brake a quarter) fixes
#: its peak speed and acceleration relative to distance / duration (and / duration²).
PROFILE_PEAK_SPEED = 4.0 / 3.0
PROFILE_PEAK_ACCEL = 16.0 / 3.0
#: rad: the QP solver meets the joint limits to about this (numerical slack, not a margin).
LIMIT_EPS = 1e-6


@dataclass
class ArmMotion:
    """Joint positions to command, one per control tick (``q[0]`` is one tick after the start)."""

    waypoint: str
    q: np.ndarray
    dt: float
    target: np.ndarray  # TCP pose in the base frame
    position_error: float  # m, at the end
    orientation_error_deg: float
    path_deviation: float  # m, largest distance from the straight line on the way
    path_deviation_deg: float

    @property
    def duration_s(self) -> float:
        return len(self.q) * self.dt


@dataclass(frozen=True)
class GripperMotion:
    waypoint: str
    width: float
    mode: Literal["move", "grasp"]
    force: float
    speed: float


def trapezoid_progress(t: np.ndarray, duration: float) -> np.ndarray:
    """Path fraction s(t) in [0, 1] of a symmetric trapezoid lasting ``duration``.

    The shape (a quarter of the time accelerating, half cruising, a quarter braking) is
    stretched over the slower of the linear and angular parts: both then stay within their limits.
    """
    if duration <= 0:
        return np.ones_like(t)
    u = np.clip(t / duration, 0.0, 1.0)
    a = PROFILE_PEAK_ACCEL
    s = np.where(
        u < 0.25,
        0.5 * a * u * u,
        np.where(u < 0.75, 0.5 * a * 0.0625 + a * 0.25 * (u - 0.25), 1.0 - 0.5 * a * (1.0 - u) ** 2),
    )
    return np.clip(s, 0.0, 1.0)


def move_duration(T0: np.ndarray, T1: np.ndarray, speed: float, motion: MotionConfig) -> float:
    """The profile's duration, from the slower of translation and rotation.

    The fixed-shape profile peaks at 4/3 of its mean speed and accelerates at 16/3 × distance /
    duration², so both limits bound the duration.
    """
    d = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    ang = rotation_angle(T0[:3, :3].T @ T1[:3, :3])

    def need(dist: float, vmax: float, amax: float) -> float:
        if dist <= 0:
            return 0.0
        return max(PROFILE_PEAK_SPEED * dist / vmax, math.sqrt(PROFILE_PEAK_ACCEL * dist / amax))

    return max(need(d, speed, motion.linear_accel), need(ang, motion.angular_speed, motion.angular_accel))


def track_line(kin: PandaKinematics, T_goal: np.ndarray, speed: float, motion: MotionConfig, ik: IKConfig,
               waypoint: str, action: int | None, point=None) -> ArmMotion:
    """Follow the straight line from the current TCP pose to ``T_goal``; raise when it cannot.

    Near a stretched or folded arm a TCP speed can ask more of a joint than its velocity limit
    allows, and the arm lags off the line: the move is then retried slower before the waypoint
    counts as unreachable.
    """
    q0 = kin.q
    for attempt in range(motion.slowdowns + 1):
        kin.set_q(q0)
        try:
            return _track_line_once(kin, T_goal, speed / 2**attempt, motion, ik, waypoint, action, point)
        except _OffPath as e:
            if attempt == motion.slowdowns:
                raise e.error from None
    raise AssertionError("unreachable")


class _OffPath(Exception):
    def __init__(self, error: UnreachableError):
        self.error = error


def _track_line_once(kin: PandaKinematics, T_goal: np.ndarray, speed: float, motion: MotionConfig, ik: IKConfig,
                     waypoint: str, action: int | None, point) -> ArmMotion:
    dt = motion.dt
    T_start = kin.fk()
    duration = move_duration(T_start, T_goal, speed, motion)
    n = max(1, math.ceil(duration / dt - 1e-9))
    s = trapezoid_progress(np.arange(1, n + 1) * dt, n * dt)
    qs: list[np.ndarray] = []
    dev_p = dev_o = 0.0
    line = Line(T_start, T_goal)
    for k, sk in enumerate(s):
        T_k = line.at(float(sk))
        qs.append(kin.step(T_k, dt))
        ep, eo = pose_error(kin.fk(), T_k)
        dev_p, dev_o = max(dev_p, ep), max(dev_o, eo)
        if ep > ik.path_position_tolerance or eo > ik.path_orientation_tolerance_deg:
            raise _OffPath(UnreachableError(
                f"the straight path to {_where(point, T_goal)} leaves the line by {ep * 1e3:.1f} mm / {eo:.1f}° "
                f"at {100 * k / n:.0f}% of the way even at {speed:.3g} m/s (tolerance {ik.path_position_tolerance * 1e3:g} mm / "
                f"{ik.path_orientation_tolerance_deg:g}°): the joint limits hold the arm back",
                action=action, waypoint=waypoint, target=_tuple(point, T_goal), position_error=ep, orientation_error_deg=eo,
            ))
    err = kin.error(T_goal)
    settle = 0
    while not kin.within(err) and settle < ik.settle_ticks_max:
        qs.append(kin.step(T_goal, dt))
        err = kin.error(T_goal)
        settle += 1
    if not kin.within(err):
        raise UnreachableError(
            f"{_where(point, T_goal)} is not reachable: the closest reach is {err[0] * 1e3:.1f} mm / {err[1]:.2f}° away "
            f"(tolerance {ik.position_tolerance * 1e3:g} mm / {ik.orientation_tolerance_deg:g}°)",
            action=action, waypoint=waypoint, target=_tuple(point, T_goal), position_error=err[0], orientation_error_deg=err[1],
        )
    return ArmMotion(waypoint, np.array(qs), dt, T_goal, err[0], err[1], dev_p, dev_o)


def joint_move(kin: PandaKinematics, q_goal: np.ndarray, motion: MotionConfig, waypoint: str) -> ArmMotion:
    """A straight line in joint space (e.g. back home), timed by the slowest joint (speed and acceleration)."""
    dt = motion.dt
    q0 = kin.q
    q_goal = np.asarray(q_goal, dtype=float)
    dq = q_goal - q0
    vmax = kin.limits.velocity
    dist = np.abs(dq)
    duration = float(max(np.max(PROFILE_PEAK_SPEED * dist / vmax), np.max(np.sqrt(PROFILE_PEAK_ACCEL * dist / motion.joint_accel))))
    n = max(1, math.ceil(duration / dt - 1e-9))
    s = trapezoid_progress(np.arange(1, n + 1) * dt, n * dt)
    qs = q0 + s[:, None] * dq
    kin.set_q(q_goal)
    T = kin.fk()
    return ArmMotion(waypoint, qs, dt, T, 0.0, 0.0, 0.0, 0.0)


def check_limits(q_start: np.ndarray, motion: ArmMotion, limits: JointLimits, action: int | None,
                 velocity_tolerance: float = 1e-6) -> tuple[float, float]:
    """Raise ``LimitError`` if a sample leaves the joint range or a tick exceeds a velocity limit.

    Returns (smallest distance to a joint limit in rad, largest velocity as a fraction of its limit).
    """
    q = np.vstack([q_start[None, :], motion.q])
    outside = (q[1:] < limits.urdf_lower - LIMIT_EPS) | (q[1:] > limits.urdf_upper + LIMIT_EPS)
    if outside.any():
        i, j = np.argwhere(outside)[0]
        i += 1
        raise LimitError(
            f"joint {j + 1} at {q[i, j]:.4f} rad leaves its range [{limits.urdf_lower[j]:.4f}, {limits.urdf_upper[j]:.4f}] "
            f"at tick {i}", action=action, waypoint=motion.waypoint,
        )
    vel = np.abs(np.diff(q, axis=0)) / motion.dt
    ratio = vel / limits.velocity
    worst = np.unravel_index(int(np.argmax(ratio)), ratio.shape) if ratio.size else (0, 0)
    if ratio.size and ratio[worst] > 1.0 + velocity_tolerance:
        raise LimitError(
            f"joint {worst[1] + 1} moves at {vel[worst]:.3f} rad/s, over its limit {limits.velocity[worst[1]]:.3f} rad/s, "
            f"at tick {worst[0] + 1}", action=action, waypoint=motion.waypoint,
        )
    margin = float(np.min(np.minimum(q - limits.urdf_lower, limits.urdf_upper - q)))
    return margin, float(ratio.max()) if ratio.size else 0.0


def _tuple(point, T) -> tuple[float, float, float]:
    p = point if point is not None else T[:3, 3]
    return tuple(float(x) for x in p)


def _where(point, T) -> str:
    if point is not None:
        return "(" + ", ".join(f"{x:.3f}" for x in point) + ") in the task frame"
    return "(" + ", ".join(f"{x:.3f}" for x in T[:3, 3]) + ") in the base frame"
