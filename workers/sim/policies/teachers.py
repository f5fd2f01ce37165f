"""The scripted teachers: each does its task in one multi-picker action.

- ClothFold, 2 pickers: the moving half's two corners onto the corners across the fold.
- DryCloth, 2 pickers: the two corners of the edge farthest from the plank carried over it and
  lowered on the far side, one cloth side apart along the plank, so the cloth hangs spread.
- ThreeBoxes, 3 pickers: every box onto its goal at once. With k < 3 pickers the same script
  moves k boxes per step, in an order that never places onto another box (k = 1 is the
  one-picker demo), for the 2 -> 1 and 1 -> 2 experiments.
"""

from __future__ import annotations

import numpy as np

from workers.sim.env import PickPlaceEnv
from workers.sim.policies.base import Policy, noop_action, require_pickers
from workers.sim.policies.geometry import fold_targets, hang_points, plank_far_edge
from workers.sim.variants import box_move_order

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
    """Every box not yet on its goal, k at a time; extra pickers idle."""
    cfg = env.task.cfg
    boxes = env.task.objects(env.physics)
    goals = np.asarray(cfg.goals)
    todo = [i for i in range(3) if np.linalg.norm(boxes[i, :2] - [goals[i], 0.0]) > cfg.boxes.size / 4]
    k = env.num_pickers
    if not todo:
        return noop_action(env)
    if k < len(todo):
        order = box_move_order(boxes[:, 0], goals, cfg.boxes.size + cfg.min_box_gap) or list(range(3))
        todo = [j for j in order if j in todo][:k]
    idle = noop_action(env)
    picks, places = idle[: 3 * k].reshape(k, 3), idle[3 * k:].reshape(k, 3)
    picks[:len(todo)] = env.action_space.to_normalized(boxes[todo])
    places[:len(todo)] = env.action_space.to_normalized(box_place_points(env)[todo])
    return np.concatenate([picks.ravel(), places.ravel()])


_TEACHERS: dict[str, Policy] = {
    "cloth_fold": cloth_fold_teacher,
    "dry_cloth": dry_cloth_teacher,
    "three_boxes": three_boxes_teacher,
}


def teacher_policy(task: str) -> Policy:
    """The scripted teacher of ``task`` (run it in an env with ``TEACHER_PICKERS[task]`` pickers)."""
    return _TEACHERS[task]
