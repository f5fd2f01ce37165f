"""The task side (dm_control's split): what a pick-and-place task adds to its physics.

A task builds its world's MJCF, puts a variant into the physics at the start of an episode,
runs one pick-and-place per action (``before_step``), and reads observations and its
performance metric (the reward) from the physics. Subclasses fill in the task-specific parts.
"""

from __future__ import annotations

import collections
import itertools
from abc import abstractmethod
from typing import Literal

import numpy as np
from dm_control.rl import control
from dm_env import specs

from workers.sim.action_space import PickPlaceActionSpace
from workers.sim.metrics import normalized_performance
from workers.sim.physics import SimPhysics
from workers.sim.pickers import PickAndPlace, PickPlaceResult, grasp_basin_centre
from workers.sim.variants import TaskVariant, default_variant


#: Where ``snap_picks`` moves a pick: onto what it grasps, or to the middle of the picks that grasp it.
SnapTarget = Literal["grasped", "basin"]


class PickPlaceTask(control.Task):
    #: The best performance the task can reach.
    p_opt: float = 0.0

    def __init__(self, cfg, num_pickers: int):
        self.cfg = cfg
        self.num_pickers = int(num_pickers)
        self.action_space = PickPlaceActionSpace(cfg.action_bounds, self.num_pickers)
        self.pick_and_place = PickAndPlace(cfg.pickers, self)
        self.variant: TaskVariant = default_variant(cfg)
        self.last_result: PickPlaceResult | None = None
        self.initial_performance: float = 0.0

    # ------------------------------------------------------------------ to implement
    @abstractmethod
    def build_xml(self) -> str:
        """The MJCF of this task's world with ``num_pickers`` pickers."""

    @abstractmethod
    def apply_variant(self, physics: SimPhysics, variant: TaskVariant) -> None:
        """Put the variant's initial conditions into a freshly reset physics."""

    @abstractmethod
    def objects(self, physics: SimPhysics) -> np.ndarray:
        """Positions (N, 3) of what the task manipulates: cloth particles or box centres."""

    @abstractmethod
    def key_points(self, physics: SimPhysics) -> np.ndarray:
        """The low-dimensional state's object part (M, 3): cloth corners or box centres."""

    @abstractmethod
    def performance(self, physics: SimPhysics) -> float:
        """The task's performance metric p(s) of the current state."""

    # Graspables, for the pickers.
    @abstractmethod
    def grasp_candidates(self, physics: SimPhysics) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def speeds(self, physics: SimPhysics) -> np.ndarray: ...

    def grasp_patch(self, physics: SimPhysics, index: int) -> tuple[np.ndarray, np.ndarray]:
        """One body is all a picker holds."""
        return np.zeros(0, dtype=int), np.zeros((0, 3))

    def max_speed(self, physics: SimPhysics) -> float:
        """The fastest graspable's speed, m/s."""
        return float(self.speeds(physics).max())

    def carry_floor(self, starts: np.ndarray, places: np.ndarray) -> np.ndarray:
        """No obstacles: nothing to clear."""
        return np.zeros(len(starts))

    def on_episode_start(self, physics: SimPhysics) -> None:
        """Hook after the variant is in place (e.g. remember the start state)."""

    # ------------------------------------------------------------------ dm_control Task API
    def set_variant(self, variant: TaskVariant) -> None:
        if variant.task != self.cfg.task:
            raise ValueError(f"variant of task {variant.task!r} given to {self.cfg.task!r}")
        self.variant = variant

    def initialize_episode(self, physics: SimPhysics) -> None:
        physics.reset_state()
        self.apply_variant(physics, self.variant)
        physics.forward()
        self.last_result = None
        self.on_episode_start(physics)
        self.initial_performance = self.performance(physics)

    def before_step(self, action, physics: SimPhysics) -> None:
        picks, places = self.action_space.decode(action)
        self.last_result = self.pick_and_place(physics, picks, places)

    def snap_picks(self, action, physics: SimPhysics, to: SnapTarget = "grasped") -> np.ndarray:
        """The same action with every pick point moved onto the particle or box it would grasp
        from the current state (``to="grasped"``), or to the middle of the picks that grasp it
        (``"basin"``, see ``grasp_basin_centre``). The pickers snap onto what they grasp anyway, so
        the outcome is the same; a dataset of snapped actions says where to pick without the noise
        of whichever point in the grasp sphere a planner happened to sample."""
        picks, places = self.action_space.decode(action)
        grasped, starts, _ = self.pick_and_place.grasps(physics, picks)
        if to == "basin":
            candidates, _ = self.grasp_candidates(physics)
            for i, g in enumerate(grasped):
                if g is not None:
                    starts[i] = grasp_basin_centre(candidates, g, self.cfg.pickers.grasp_radius)
        inside = self.action_space.contains(starts)  # a point the action space cannot say stays as it was
        return self.action_space.encode(np.where(inside[:, None], starts, picks), places)

    def idle_point(self, physics: SimPhysics) -> np.ndarray:
        """A corner of the action bounds out of every graspable's reach: a picker that picks and
        places there changes nothing. The first corner in a fixed order (top ones first) that is
        ``idle_clearance`` beyond the grasp radius, so the point stays put as things move; a policy
        copying parked pickers then learns one idle action, not a jump between near-tied corners.
        Only when no corner is that clear, the one farthest from everything graspable."""
        space = self.action_space
        candidates, _ = self.grasp_candidates(physics)
        corners = np.array(list(itertools.product(*zip(space.low, space.high))))
        corners = corners[np.argsort(-corners[:, 2], kind="stable")]
        dist = np.min(np.linalg.norm(corners[:, None, :] - candidates[None, :, :], axis=2), axis=1)
        radius = self.cfg.pickers.grasp_radius
        if dist.max() <= radius:
            raise RuntimeError("no point of the action bounds is out of every graspable's reach")
        clear = np.flatnonzero(dist > radius + self.cfg.pickers.idle_clearance)
        return corners[clear[0] if clear.size else int(np.argmax(dist))]

    def park_idle(self, action, physics: SimPhysics) -> np.ndarray:
        """The same action with every picker that would grasp nothing from the current state
        picking and placing at the idle point instead. Such a picker changes nothing wherever it
        goes, so the outcome is the same; a dataset of parked actions shows one idle action, not
        whatever point out of reach the planner happened to sample (which a policy copying it
        imprecisely may bring within reach)."""
        picks, places = self.action_space.decode(action)
        grasped, _, _ = self.pick_and_place.grasps(physics, picks)
        idle = np.array([g is None for g in grasped])[:, None]
        if idle.any():
            point = self.idle_point(physics)
            picks, places = np.where(idle, point, picks), np.where(idle, point, places)
        return self.action_space.encode(picks, places)

    def action_spec(self, physics: SimPhysics) -> specs.BoundedArray:
        return self.action_space.spec()

    def get_observation(self, physics: SimPhysics) -> collections.OrderedDict:
        pickers = physics.picker_positions()
        obs = collections.OrderedDict()
        obs["particles"] = self.objects(physics)
        obs["pickers"] = pickers
        obs["state"] = np.concatenate([self.key_points(physics).ravel(), pickers.ravel()])
        return obs

    def get_reward(self, physics: SimPhysics) -> float:
        return self.performance(physics)

    def normalized_performance(self, physics: SimPhysics) -> float:
        return normalized_performance(self.performance(physics), self.initial_performance, self.p_opt)
