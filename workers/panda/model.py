"""The one Panda description both the planner (placo) and the simulator (MuJoCo) load.

example-robot-data ships the URDF and meshes inside its wheel (under ``cmeel.prefix/share``),
addressed with ``package://`` URIs. Rather than depend on ``ROS_PACKAGE_PATH`` being set in the
environment of every process, the URIs are resolved to absolute paths here and the text is
handed to each loader, so both always read the very same file.
"""

from __future__ import annotations

import functools
import importlib.metadata
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workers.panda.config import PandaModelConfig

PACKAGE_URI = "package://"
URDF_IN_PACKAGE = "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf"


@functools.lru_cache(maxsize=None)
def package_share() -> Path:
    """The ``share`` folder the ``package://`` URIs are relative to (the ROS_PACKAGE_PATH entry)."""
    dist = importlib.metadata.distribution("example-robot-data")
    urdf = Path(str(dist.locate_file(URDF_IN_PACKAGE)))
    if not urdf.is_file():
        raise FileNotFoundError(f"example-robot-data is installed but has no {URDF_IN_PACKAGE}")
    return urdf.parents[4]


def urdf_path(cfg: PandaModelConfig) -> Path:
    return Path(cfg.urdf) if cfg.urdf else package_share() / "example-robot-data/robots/panda_description/urdf/panda.urdf"


@functools.lru_cache(maxsize=8)
def _resolved(path: str, share: str) -> str:
    return Path(path).read_text().replace(PACKAGE_URI, share.rstrip("/") + "/")


def resolved_urdf(cfg: PandaModelConfig) -> str:
    """The URDF text with every ``package://`` URI made an absolute file path."""
    return _resolved(str(urdf_path(cfg)), str(package_share()))


@dataclass(frozen=True)
class JointLimits:
    """Arm joint limits as the planner uses them (the URDF's, narrowed by the margin and scale)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    urdf_lower: np.ndarray
    urdf_upper: np.ndarray
    urdf_velocity: np.ndarray


def import_placo():
    """placo, without the deprecation warning its bundled hpp-fcl prints on import."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import placo
    return placo


def load_placo_robot(cfg: PandaModelConfig):
    """A placo ``RobotWrapper`` of the Panda (meshes skipped: the planner needs no collisions)."""
    placo = import_placo()

    robot = placo.RobotWrapper("", placo.Flags.ignore_collisions, resolved_urdf(cfg))
    missing = [j for j in (*cfg.arm_joints, *cfg.finger_joints) if j not in list(robot.joint_names())]
    if missing:
        raise ValueError(f"{urdf_path(cfg)} has no joint(s) {', '.join(missing)}")
    if cfg.tcp_frame not in list(robot.frame_names()):
        raise ValueError(f"{urdf_path(cfg)} has no frame {cfg.tcp_frame!r}")
    return robot


def joint_limits(robot, cfg: PandaModelConfig) -> JointLimits:
    lo, hi, vel = [], [], []
    for name in cfg.arm_joints:
        a, b = robot.get_joint_limits(name)
        lo.append(a)
        hi.append(b)
        vel.append(robot.model.velocityLimit[robot.get_joint_v_offset(name)])
    lo, hi, vel = np.array(lo), np.array(hi), np.array(vel)
    if np.any(hi - lo <= 2 * cfg.joint_limit_margin):
        raise ValueError(f"joint_limit_margin {cfg.joint_limit_margin} rad leaves no range on some joint")
    return JointLimits(
        lower=lo + cfg.joint_limit_margin,
        upper=hi - cfg.joint_limit_margin,
        velocity=vel * cfg.velocity_scale,
        urdf_lower=lo,
        urdf_upper=hi,
        urdf_velocity=vel,
    )
