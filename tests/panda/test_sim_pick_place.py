"""The simulated Panda grasps boxes with its real fingers, driven over the bus by the executor."""

from __future__ import annotations

import numpy as np
import pytest

from workers.panda.config import BaseCalibration, ExecutorConfig, PlannerConfig, SimDriverConfig
from workers.panda.executor import PandaExecutor
from workers.panda.planner import ActionPlanner
from workers.panda.sim_driver import SimPandaDriver
from workers.panda.sim_scene import boxes_from_task
from workers.panda.waypoints import CLOSE, PickPlaceAction


def _rests_on_table(driver: SimPandaDriver, name: str, half: float) -> bool:
    return abs(driver.object_position(name)[2] - half) < 2e-3


def test_pick_and_place_a_cube(bus, planner):
    driver_side, exec_side = bus
    with SimPandaDriver(SimDriverConfig()) as driver, PandaExecutor(exec_side, ExecutorConfig(), planner) as ex:
        driver.serve(driver_side)
        ex.wait_for_driver()
        start = driver.object_position("cube")
        place = (0.4, 0.12, 0.025)
        rep = ex.execute(PickPlaceAction(pick=tuple(start), place=place))
        assert rep.grasped is True
        close = next(g for g in rep.gripper if g.waypoint == CLOSE)
        assert close.width == pytest.approx(0.05, abs=3e-3)  # the fingers stopped on the 5 cm cube
        assert rep.tracking_error.max() < 0.02
        ex.hold(0.3)
        end = driver.object_position("cube")
        assert np.linalg.norm(end[:2] - np.array(place[:2])) < 0.01
        assert _rests_on_table(driver, "cube", 0.025)
        # The TCP reported by the simulator is where the planner put it (same URDF, same frame).
        tcp_plan = planner.tcp_in_task(ex.current_q())[:3, 3]
        assert driver.tcp_position() == pytest.approx(tcp_plan, abs=2e-3)


def test_three_boxes_with_the_panda(bus, kin):
    """ThreeBoxes' own sizes and base placement: two boxes carried to their goals in turn."""
    from workers.sim.config import ThreeBoxesConfig

    task = ThreeBoxesConfig()
    cal = BaseCalibration.from_robot_base(task.robot_base)
    starts = (0.45, 0.62, 0.30)
    sim_cfg = SimDriverConfig(calibration=cal, objects=boxes_from_task(task, starts))
    planner = ActionPlanner(PlannerConfig(calibration=cal), kinematics=kin)
    driver_side, exec_side = bus
    half = task.boxes.size / 2
    with SimPandaDriver(sim_cfg) as driver, PandaExecutor(exec_side, ExecutorConfig(planner=planner.cfg), planner) as ex:
        driver.serve(driver_side)
        ex.wait_for_driver()
        for i, (box, goal) in enumerate([("box2", task.goals[2]), ("box1", task.goals[1])]):
            pick = driver.object_position(box)
            rep = ex.execute(PickPlaceAction(pick=tuple(pick), place=(goal, 0.0, half)), index=i)
            assert rep.grasped is True, box
        ex.hold(0.3)
        for box, goal in [("box2", task.goals[2]), ("box1", task.goals[1])]:
            p = driver.object_position(box)
            assert abs(p[0] - goal) < 0.01 and abs(p[1]) < 0.01, (box, p)
            assert _rests_on_table(driver, box, half)
        assert driver.object_position("box0") == pytest.approx((starts[0], 0.0, half), abs=3e-3)  # untouched


def test_scene_takes_the_task_camera():
    import mujoco

    from workers.panda.sim_scene import camera_xml
    from workers.sim.config import ThreeBoxesConfig

    cam = ThreeBoxesConfig().camera
    driver = SimPandaDriver(SimDriverConfig(), extra_worldbody=camera_xml(cam))
    cid = mujoco.mj_name2id(driver.model, mujoco.mjtObj.mjOBJ_CAMERA, "fixed")
    assert cid >= 0
    # It looks at the configured point: the camera's -z axis passes through lookat.
    mujoco.mj_forward(driver.model, driver.data)
    pos = driver.data.cam_xpos[cid]
    forward = -driver.data.cam_xmat[cid].reshape(3, 3)[:, 2]
    to_target = np.asarray(cam.lookat) - pos
    assert np.cross(forward, to_target / np.linalg.norm(to_target)) == pytest.approx(np.zeros(3), abs=1e-6)
