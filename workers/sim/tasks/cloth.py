"""What the two cloth tasks share: the flexcomp grid, its corners, and placing it by a variant."""

from __future__ import annotations

import math

import numpy as np

from workers.sim.config import GRID_TOLERANCE
from workers.sim.physics import SimPhysics
from workers.sim.tasks.base import PickPlaceTask
from workers.sim.variants import TaskVariant


def grid_index(rest: np.ndarray, resolution: int) -> np.ndarray:
    """``grid[ix, iy]``: the vertex id at column ix (along x) and row iy (along y) of a flat grid."""
    r = np.round(rest, 6)
    order = np.lexsort((r[:, 1], r[:, 0]))  # by x, then y
    return order.reshape(resolution, resolution)


def rotation_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ClothTask(PickPlaceTask):
    """A square cloth lying flat; variants rotate it about z and move its centre."""

    def __init__(self, cfg, num_pickers: int):
        super().__init__(cfg, num_pickers)
        self._grid: np.ndarray | None = None

    def grid(self, physics: SimPhysics) -> np.ndarray:
        if self._grid is None:
            self._grid = grid_index(physics.cloth_rest, self.cfg.cloth.resolution)
        return self._grid

    def corner_ids(self, physics: SimPhysics) -> np.ndarray:
        """Vertex ids of the corners (0, 0), (0, n−1), (n−1, 0), (n−1, n−1) as [ix, iy]."""
        g = self.grid(physics)
        return np.array([g[0, 0], g[0, -1], g[-1, 0], g[-1, -1]])

    def apply_variant(self, physics: SimPhysics, variant: TaskVariant) -> None:
        rest = physics.cloth_rest
        centre = rest.mean(axis=0)
        rot = rotation_z(variant.cloth_rotation_deg)
        offset = np.array([variant.cloth_offset[0], variant.cloth_offset[1], 0.0])
        centre_xy0 = np.array([centre[0], centre[1], 0.0])
        physics.set_particles((rest - centre_xy0) @ rot.T + offset)

    def objects(self, physics: SimPhysics) -> np.ndarray:
        return physics.particles()

    def key_points(self, physics: SimPhysics) -> np.ndarray:
        return physics.particles()[self.corner_ids(physics)]

    def grasp_candidates(self, physics: SimPhysics) -> tuple[np.ndarray, np.ndarray]:
        return physics.particles(), physics.cloth_vertex_bodies

    def speeds(self, physics: SimPhysics) -> np.ndarray:
        return physics.cloth_speeds()

    def grasp_patch(self, physics: SimPhysics, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The particles within the pickers' patch radius of particle ``index`` on the flat
        grid, by rest position: a folded or crumpled cloth's other layers are never pinched."""
        if self.cfg.grasp_patch_size == 1:  # the grid is coarser than the patch: every grasp until now
            return super().grasp_patch(physics, index)
        rest = physics.cloth_rest
        reach = self.cfg.pickers.grasp_patch_radius + GRID_TOLERANCE
        near = np.flatnonzero(np.linalg.norm(rest - rest[index], axis=1) <= reach)
        near = near[near != index]
        positions = physics.particles()
        return physics.cloth_vertex_bodies[near], positions[near] - positions[index]
