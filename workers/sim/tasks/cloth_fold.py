"""ClothFold: fold a flat square cloth in half along its centre line.

The moving half is the grid's columns ix < n/2; each of its particles should end on its mirror
across the fold line (column n − 1 − ix); the other half should not move (penalty weight 1.2).
"""

from __future__ import annotations

import numpy as np

from workers.sim import metrics, scene
from workers.sim.config import ClothFoldConfig
from workers.sim.physics import SimPhysics
from workers.sim.tasks.cloth import ClothTask


class ClothFold(ClothTask):
    p_opt = metrics.CLOTH_FOLD_P_OPT
    cfg: ClothFoldConfig

    def build_xml(self) -> str:
        return scene.cloth_fold_xml(self.cfg, self.num_pickers)

    def on_episode_start(self, physics: SimPhysics) -> None:
        self.initial_particles = physics.particles()

    def fold_pairs(self, physics: SimPhysics) -> tuple[np.ndarray, np.ndarray]:
        return metrics.fold_pairs(self.grid(physics))

    def performance(self, physics: SimPhysics) -> float:
        moving, fixed = self.fold_pairs(physics)
        return metrics.cloth_fold_performance(
            physics.particles(), self.initial_particles, moving, fixed, self.cfg.fixed_half_penalty
        )
