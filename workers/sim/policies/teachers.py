"""The scripted teachers: each does its task in one multi-picker action.

- ClothFold, 2 pickers: the moving half's two corners onto the corners across the fold.
- DryCloth, 2 pickers: the two corners of the edge farthest from the plank carried over it and
  lowered on the far side, one cloth side apart along the plank, so the cloth hangs spread.
- ThreeBoxes, 3 pickers: every box onto its goal at once.
"""

from __future__ import annotations

import numpy as np

from workers.sim.env import PickPlaceEnv
from workers.sim.policies.base import Policy, noop_action, require_pickers
from workers.sim.policies.geometry import fold_targets, hang_points, plank_far_edge

TEACHER_PICKERS = {"cloth_fold": 2, "dry_cloth": 2, "three_boxes": 3}


def cloth_fold_teacher(env: PickPlaceEnv, rng: np.random.Generator | None = None) -> np.ndarray:
    require_pickers(env, 2, "the ClothFold teacher")
    if env.step_count > 0:
        return noop_action(env)
    n = env.task.cfg.cloth.resolution
    picks, places = fold_targets(env, [0, n - 1])
    return env.action_space.encode(picks, places)


def dry_cloth_teacher(env: PickPlaceEnv, rng: np.random.Generator | None = None) -> np.ndarray:
    require_pickers(env, 2, "the DryCloth teacher")
    if env.step_count > 0:
        return noop_action(env)
    picks, _ = plank_far_edge(env)
    places = hang_points(env.task.cfg, float(picks[:, 1].mean()), env.task.cfg.hang_separation * env.task.cfg.cloth.size)
    return env.action_space.encode(picks, places)


def box_place_points(env: PickPlaceEnv) -> np.ndarray:
    goals = env.task.goal_positions()
    return goals + np.array([0.0, 0.0, env.task.cfg.place_clearance])


def three_boxes_teacher(env: PickPlaceEnv, rng: np.random.Generator | None = None) -> np.ndarray:
    require_pickers(env, 3, "the ThreeBoxes teacher")
    if env.step_count > 0:
        return noop_action(env)
    return env.action_space.encode(env.task.objects(env.physics), box_place_points(env))


_TEACHERS: dict[str, Policy] = {
    "cloth_fold": cloth_fold_teacher,
    "dry_cloth": dry_cloth_teacher,
    "three_boxes": three_boxes_teacher,
}


def teacher_policy(task: str) -> Policy:
    """The scripted teacher of ``task`` (run it in an env with ``TEACHER_PICKERS[task]`` pickers)."""
    return _TEACHERS[task]
