"""placo IK of the Panda: reaches what is reachable within 1 mm and 1°, and says so when not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workers.panda.config import BaseCalibration
from workers.panda.errors import UnreachableError
from workers.panda.frames import apply, base_to_task, interpolate, pose_error, task_to_base, top_down, transform
from workers.panda.model import package_share, resolved_urdf
from workers.panda.config import PandaModelConfig

MM = 1e-3


def test_urdf_comes_from_example_robot_data_with_meshes_resolved():
    text = resolved_urdf(PandaModelConfig())
    assert "package://" not in text
    assert str(package_share()) in text
    assert (package_share() / "example-robot-data/robots/panda_description/meshes/collision/link0.stl").is_file()


def test_home_hand_points_down(kin):
    T = kin.fk(np.array(kin.model_cfg.home))
    assert T[2, 2] == pytest.approx(-1.0, abs=1e-3)  # approach axis straight down
    _, rot = pose_error(T, transform(top_down(0.0), T[:3, 3]))
    assert rot < 0.1


def test_reaches_sampled_reachable_poses(kin):
    """Poses the arm provably reaches (forward kinematics of sampled joint angles), solved from home."""
    rng = np.random.default_rng(7)
    home = np.array(kin.model_cfg.home)
    for _ in range(40):
        q = np.clip(home + rng.uniform(-0.6, 0.6, 7), kin.limits.lower, kin.limits.upper)
        target = kin.fk(q)
        res = kin.solve(target, home)
        assert res.converged, res
        p, o = pose_error(kin.fk(res.q), target)
        assert p <= 1 * MM and o <= 1.0
        assert np.all(res.q >= kin.limits.lower - 1e-9) and np.all(res.q <= kin.limits.upper + 1e-9)


def test_reaches_top_down_grasps_over_the_three_boxes_workspace(kin):
    """Every top-down grasp over ThreeBoxes' line (0.3–0.75 m in front of the base) at the natural yaw."""
    rng = np.random.default_rng(3)
    home = np.array(kin.model_cfg.home)
    for _ in range(40):
        x, y, z = rng.uniform(0.3, 0.75), rng.uniform(-0.15, 0.15), rng.uniform(0.01, 0.3)
        target = transform(top_down(math.atan2(y, x)), (x, y, z))
        q = kin.reach(target, home)
        p, o = pose_error(kin.fk(q), target)
        assert p <= 1 * MM and o <= 1.0, (x, y, z, p, o)


@pytest.mark.parametrize("point", [(1.2, 0.0, 0.1), (0.0, 0.0, -0.5), (0.3, 0.9, 0.6)])
def test_rejects_unreachable_poses_with_the_error(kin, point):
    target = transform(top_down(0.0), point)
    with pytest.raises(UnreachableError, match="not reachable") as info:
        kin.reach(target, np.array(kin.model_cfg.home))
    err = info.value
    assert err.position_error > 1 * MM or err.orientation_error_deg > 1.0
    assert err.target == pytest.approx(point)


def test_calibration_maps_task_frame_to_base_and_back():
    cal = BaseCalibration(position=(0.2, -0.1, 0.05), yaw_deg=90.0)
    T = task_to_base(cal)
    # The base faces the task frame's +y: a point 0.5 m along task +y from the base is 0.5 m ahead.
    assert apply(T, (0.2, 0.4, 0.05)) == pytest.approx((0.5, 0.0, 0.0), abs=1e-12)
    p = np.array([0.3, 0.2, 0.1])
    assert apply(base_to_task(cal), apply(T, p)) == pytest.approx(p)


def test_calibration_defaults_agree_with_three_boxes_robot_base():
    from workers.sim.config import ThreeBoxesConfig

    cal = BaseCalibration.from_robot_base(ThreeBoxesConfig().robot_base)
    assert cal == BaseCalibration()


def test_geodesic_interpolation_ends_exactly():
    T0 = transform(top_down(0.0), (0.4, 0.0, 0.3))
    T1 = transform(top_down(math.radians(170)), (0.5, 0.1, 0.1))
    assert pose_error(interpolate(T0, T1, 0.0), T0) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert pose_error(interpolate(T0, T1, 1.0), T1) == pytest.approx((0.0, 0.0), abs=1e-6)
    mid = interpolate(T0, T1, 0.5)
    assert pose_error(mid, T0)[1] == pytest.approx(85.0, abs=1e-6)
    assert np.allclose(mid[:3, :3] @ mid[:3, :3].T, np.eye(3), atol=1e-9)
