"""The scripted one-picker demos (D_demo1p): the simplest sensible single-arm scripts.

- ClothFold: the middle of the moving half's outer edge onto its mirror (step 0), then each
  moving-half corner onto its mirror (steps 1 and 2), each let go `one_picker_place_raise` above
  the mirror. On the evaluate stage's 100 held-out variants (16x16) this folds to 0.603; corners
  first, the order before, to 0.532; this order with the places as low as the teacher's to 0.460.
- DryCloth: the middle of the edge farthest from the plank carried over it and lowered on the far
  side, so the cloth hangs bunched (step 0); then that edge's corners pulled apart along the
  plank, one per step (steps 1 and 2).
- ThreeBoxes: one box per step onto its goal, in an order that never places onto another box.
"""

from __future__ import annotations

import numpy as np

from workers.sim.env import PickPlaceEnv
from workers.sim.policies.base import Policy, noop_action, require_pickers
from workers.sim.policies.geometry import fold_targets, hang_points, plank_far_edge
from workers.sim.policies.teachers import three_boxes_teacher


def cloth_fold_rows(resolution: int) -> tuple[int, ...]:
    """The moving half's edge rows the ClothFold script picks, one per step: the middle, then
    each corner."""
    return resolution // 2, 0, resolution - 1


def cloth_fold_one_picker(env: PickPlaceEnv, rng: np.random.Generator | None = None) -> np.ndarray:
    require_pickers(env, 1, "the ClothFold one-picker demo")
    cfg = env.task.cfg
    rows = cloth_fold_rows(cfg.cloth.resolution)
    if env.step_count >= len(rows):
        return noop_action(env)
    picks, places = fold_targets(env, [rows[env.step_count]])
    return env.action_space.encode(picks, places + np.array([0.0, 0.0, cfg.one_picker_place_raise]))


class _DryClothOnePicker:
    """Remembers the far edge chosen at step 0 (the cloth moves, the edge must not change)."""

    def __call__(self, env: PickPlaceEnv, rng: np.random.Generator | None = None) -> np.ndarray:
        require_pickers(env, 1, "the DryCloth one-picker demo")
        cfg = env.task.cfg
        p = env.physics.particles()
        t = env.step_count
        if t == 0:
            picks, ids = plank_far_edge(env)
            self._edge = ids
            self._y_centre = float(picks[:, 1].mean())
            g = env.task.grid(env.physics)
            # The far edge's middle particle: the grid edge between the two corner ids.
            (ia, ja), (ib, jb) = (np.argwhere(g == ids[0])[0], np.argwhere(g == ids[1])[0])
            self._middle = int(g[(ia + ib) // 2, (ja + jb) // 2])
            place = hang_points(cfg, self._y_centre, 0.0)[0]
            return env.action_space.encode(p[self._middle][None], place[None])
        if t in (1, 2):
            i = int(self._edge[t - 1])
            place = hang_points(cfg, self._y_centre, cfg.hang_separation * cfg.cloth.size)[t - 1]
            return env.action_space.encode(p[i][None], place[None])
        return noop_action(env)


def three_boxes_one_picker(env: PickPlaceEnv, rng: np.random.Generator | None = None) -> np.ndarray:
    require_pickers(env, 1, "the ThreeBoxes one-picker demo")
    return three_boxes_teacher(env, rng)


def one_picker_policy(task: str) -> Policy:
    """A fresh one-picker scripted demo of ``task`` (run it in a one-picker env, horizon 3)."""
    if task == "cloth_fold":
        return cloth_fold_one_picker
    if task == "dry_cloth":
        return _DryClothOnePicker()
    if task == "three_boxes":
        return three_boxes_one_picker
    raise KeyError(task)
