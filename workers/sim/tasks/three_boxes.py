"""ThreeBoxes: three boxes on a line (x axis, y = 0), each to its own goal.

Sized and placed for a Franka Panda whose base sits at ``cfg.robot_base`` in the task frame
(default: the origin, facing +x): cubes under 8 cm, the line 0.3–0.75 m in front of the base.
"""

from __future__ import annotations

import mujoco
import numpy as np

from workers.sim import metrics, scene
from workers.sim.config import ThreeBoxesConfig
from workers.sim.physics import SimPhysics
from workers.sim.tasks.base import PickPlaceTask
from workers.sim.variants import TaskVariant


class ThreeBoxes(PickPlaceTask):
    p_opt = metrics.THREE_BOXES_P_OPT
    cfg: ThreeBoxesConfig

    def build_xml(self) -> str:
        return scene.three_boxes_xml(self.cfg, self.num_pickers)

    def box_ids(self, physics: SimPhysics) -> np.ndarray:
        return np.array([mujoco.mj_name2id(physics.m, mujoco.mjtObj.mjOBJ_BODY, scene.box_body_name(i)) for i in range(3)])

    def box_rest_z(self) -> float:
        return self.cfg.boxes.size / 2

    def goal_positions(self) -> np.ndarray:
        return np.array([[x, 0.0, self.box_rest_z()] for x in self.cfg.goals])

    def apply_variant(self, physics: SimPhysics, variant: TaskVariant) -> None:
        assert variant.box_starts is not None, "a ThreeBoxes variant needs box_starts"
        for body, x in zip(self.box_ids(physics), variant.box_starts):
            physics.set_free_body(int(body), np.array([x, 0.0, self.box_rest_z()]))

    def objects(self, physics: SimPhysics) -> np.ndarray:
        return physics.body_positions(self.box_ids(physics))

    def key_points(self, physics: SimPhysics) -> np.ndarray:
        return self.objects(physics)

    def performance(self, physics: SimPhysics) -> float:
        return metrics.three_boxes_performance(self.objects(physics), self.goal_positions())

    def grasp_candidates(self, physics: SimPhysics) -> tuple[np.ndarray, np.ndarray]:
        return self.objects(physics), self.box_ids(physics)

    def speeds(self, physics: SimPhysics) -> np.ndarray:
        return physics.body_speeds(self.box_ids(physics))
