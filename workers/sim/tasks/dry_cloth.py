"""DryCloth: pick a cloth up from the ground and hang it over a plank, spread along it.

The plank is a static bar along y at x = plank.x, its top at plank.top, with no legs, so the
cloth can start under it; variants rotate the cloth and move it relative to the plank.
"""

from __future__ import annotations

import numpy as np

from workers.sim import metrics, scene
from workers.sim.config import DryClothConfig
from workers.sim.physics import SimPhysics
from workers.sim.tasks.cloth import ClothTask


class DryCloth(ClothTask):
    p_opt = metrics.DRY_CLOTH_P_OPT
    cfg: DryClothConfig

    def build_xml(self) -> str:
        return scene.dry_cloth_xml(self.cfg, self.num_pickers)

    def carry_floor(self, starts: np.ndarray, places: np.ndarray) -> np.ndarray:
        """The plank's top for pickers whose start and place lie on opposite sides of the plank,
        0 for the others: a carry goes over the plank, not into it."""
        x = self.cfg.plank.x
        crosses = (starts[:, 0] - x) * (places[:, 0] - x) < 0
        return np.where(crosses, self.cfg.plank.top, 0.0)

    def hanging_height(self) -> float:
        """A particle above this is off the ground."""
        return self.cfg.cloth.particle_radius + self.cfg.ground_clearance

    def on_plank(self, physics: SimPhysics) -> bool:
        """Whether the cloth rests on the plank (a particle within reach of its axis)."""
        pl, c = self.cfg.plank, self.cfg.cloth
        half = pl.thickness / 2 if pl.shape == "capsule" else max(pl.thickness, pl.height) / 2
        axis_z = pl.top - (pl.thickness / 2 if pl.shape == "capsule" else pl.height / 2)
        reach = half + c.particle_radius + self.cfg.support_tolerance
        return metrics.touches_rail(physics.particles(), pl.x, axis_z, reach)

    def performance_terms(self, physics: SimPhysics) -> tuple[float, float]:
        """(hanging fraction, spread), each in [0, 1]."""
        return metrics.dry_cloth_terms(
            physics.particles(), self.cfg.plank.x, self.hanging_height(), self.cfg.cloth.size, self.on_plank(physics)
        )

    def performance(self, physics: SimPhysics) -> float:
        return metrics.dry_cloth_performance(
            physics.particles(),
            self.cfg.plank.x,
            self.hanging_height(),
            self.cfg.cloth.size,
            self.cfg.spread_weight,
            self.on_plank(physics),
        )
