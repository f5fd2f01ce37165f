"""Rigid transforms between the task frame and the robot base, and how far two poses differ.

Poses are 4×4 homogeneous matrices (what placo takes and returns). Kept in numpy so planning
code never needs a second geometry library.
"""

from __future__ import annotations

import math

import numpy as np

from workers.panda.config import BaseCalibration

_EYE3 = np.eye(3)
_EYE4 = np.eye(4)


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(rotation: np.ndarray, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def task_to_base(cal: BaseCalibration) -> np.ndarray:
    """T_base_task: maps task-frame coordinates into the base frame."""
    T_task_base = transform(rot_z(cal.yaw), cal.position)
    return np.linalg.inv(T_task_base)


def base_to_task(cal: BaseCalibration) -> np.ndarray:
    return transform(rot_z(cal.yaw), cal.position)


def apply(T: np.ndarray, point) -> np.ndarray:
    return T[:3, :3] @ np.asarray(point, dtype=float) + T[:3, 3]


def top_down(yaw: float) -> np.ndarray:
    """TCP rotation whose approach axis (z) points straight down, its x axis at ``yaw`` about z.

    At yaw 0 this is the home posture's hand: x forward, fingers closing along ±y.
    """
    flip = np.diag([1.0, -1.0, -1.0])
    return rot_z(yaw) @ flip


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix, robust near 0 and π."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


def pose_error(T_achieved: np.ndarray, T_target: np.ndarray) -> tuple[float, float]:
    """(position error in m, orientation error in deg)."""
    d = T_achieved[:3, 3] - T_target[:3, 3]
    dp = math.sqrt(float(d @ d))
    # trace(A^T B) without forming the product: this runs once per control tick.
    c = (float(np.sum(T_achieved[:3, :3] * T_target[:3, :3])) - 1.0) / 2.0
    return dp, math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (axis × angle)."""
    angle = rotation_angle(R)
    if angle < 1e-9:
        return np.zeros(3)
    if math.pi - angle < 1e-6:
        # Near π the antisymmetric part vanishes; read the axis off the symmetric part.
        M = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(M), 0.0, None))
        i = int(np.argmax(axis))
        axis[:] = M[i] / axis[i]
        return axis / np.linalg.norm(axis) * angle
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2.0 * math.sin(angle))
    return w * angle


class Line:
    """Straight line in position and shortest-arc rotation (geodesic) from T0 to T1.

    The rotation's axis is found once; each ``at(s)`` is then a Rodrigues formula, which matters
    because a trajectory asks for one pose per control tick.
    """

    def __init__(self, T0: np.ndarray, T1: np.ndarray):
        self.p0 = T0[:3, 3].copy()
        self.dp = T1[:3, 3] - self.p0
        self.R0 = T0[:3, :3].copy()
        w = _log_so3(self.R0.T @ T1[:3, :3])
        self.angle = float(np.linalg.norm(w))
        k = w / self.angle if self.angle > 1e-12 else np.zeros(3)
        self.K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        self.K2 = self.K @ self.K

    def at(self, s: float) -> np.ndarray:
        a = self.angle * s
        T = _EYE4.copy()
        T[:3, :3] = self.R0 @ (_EYE3 + math.sin(a) * self.K + (1.0 - math.cos(a)) * self.K2)
        T[:3, 3] = self.p0 + s * self.dp
        return T


def interpolate(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """The pose a fraction ``s`` in [0, 1] along ``Line(T0, T1)``."""
    return Line(T0, T1).at(s)


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def tcp_yaw(T: np.ndarray) -> float:
    """Yaw of the TCP's x axis projected onto the horizontal plane."""
    return math.atan2(T[1, 0], T[0, 0])
