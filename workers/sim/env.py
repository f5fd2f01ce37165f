"""The environment: a ``dm_env.Environment`` over one task and its physics.

``reset(variant)`` starts an episode from a variant (one is drawn from the environment's own
seeded sampler when none is given); ``step(action)`` runs one whole pick-and-place and returns a
``TimeStep`` whose reward is the task's performance p(s_t). The episode ends (truncation,
discount 1) after ``horizon`` actions. Observations:

- ``particles`` (N, 3) float64: cloth particles, or the 3 box centres for ThreeBoxes;
- ``pickers`` (k, 3) float64: picker positions;
- ``state`` (3M + 3k,) float64: the low-dimensional state, cloth corners (M = 4) or box centres
  (M = 3), then picker positions;
- ``image`` (H, W, 3) uint8: the fixed camera, when ``camera.render`` is on.

z is up in every task frame.
"""

from __future__ import annotations

import collections

import dm_env
import numpy as np
from dm_env import specs

from workers.sim.config import ClothFoldConfig, DryClothConfig, ThreeBoxesConfig
from workers.sim.physics import SimPhysics
from workers.sim.render import CameraRenderer
from workers.sim.tasks import TASKS, PickPlaceTask
from workers.sim.tasks.base import SnapTarget
from workers.sim.variants import TaskVariant, VariantSampler

AnyTaskConfig = ClothFoldConfig | DryClothConfig | ThreeBoxesConfig


class PickPlaceEnv(dm_env.Environment):
    def __init__(self, task: PickPlaceTask, physics: SimPhysics, sampler: VariantSampler):
        self.task = task
        self.physics = physics
        self.sampler = sampler
        self.horizon = task.cfg.horizon
        cam = task.cfg.camera
        self._renderer = CameraRenderer(physics, cam.width, cam.height) if cam.render else None
        self._next_variant_index = 0
        self._step_count = 0
        self._needs_reset = True
        self.task.initialize_episode(self.physics)

    # ------------------------------------------------------------------ dm_env API
    def reset(self, variant: TaskVariant | None = None) -> dm_env.TimeStep:
        if variant is None:
            variant = self.sampler(self._next_variant_index)
            self._next_variant_index += 1
        self.task.set_variant(variant)
        self.task.initialize_episode(self.physics)
        self._step_count = 0
        self._needs_reset = False
        return dm_env.restart(self._observation())

    def step(self, action) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()
        # Executed at the precision the trajectory log keeps (float32), so that a logged episode
        # replays to itself: a cloth's outcome moves for changes of the action far below a
        # micrometre, and a DryCloth D_student replayed from its float32 log scored 0.641
        # against the 0.751 its float64 actions had reached.
        self.task.before_step(np.asarray(action, dtype=np.float32).astype(float), self.physics)
        self.task.after_step(self.physics)
        self._step_count += 1
        reward = self.task.get_reward(self.physics)
        obs = self._observation()
        if self._step_count >= self.horizon:
            self._needs_reset = True
            return dm_env.truncation(reward, obs)
        return dm_env.transition(reward, obs)

    def action_spec(self) -> specs.BoundedArray:
        return self.task.action_spec(self.physics)

    def snap_picks(self, action, to: SnapTarget = "grasped") -> np.ndarray:
        """``action`` with its picks on what they grasp from the current state, or in the middle
        of the picks that grasp it (same outcome; ``PickPlaceTask.snap_picks``)."""
        return self.task.snap_picks(action, self.physics, to)

    def park_idle(self, action) -> np.ndarray:
        """``action`` with its pickers that grasp nothing from the current state at the idle point
        (same outcome)."""
        return self.task.park_idle(action, self.physics)

    def observation_spec(self) -> collections.OrderedDict:
        out = collections.OrderedDict()
        for key, value in self.task.get_observation(self.physics).items():
            out[key] = specs.Array(value.shape, value.dtype, name=key)
        if self._renderer is not None:
            cam = self.task.cfg.camera
            out["image"] = specs.Array((cam.height, cam.width, 3), np.uint8, name="image")
        return out

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ extras
    def render_state(self, particles: np.ndarray, pickers: np.ndarray) -> np.ndarray:
        """The camera's image of the cloth at rest at ``particles`` (N, 3), the pickers at
        ``pickers`` (k, 3): a logged state drawn again, e.g. after moving it. The episode under
        way, if any, is lost."""
        if self._renderer is None:
            raise ValueError("the env's camera has render: false")
        self._needs_reset = True
        self.physics.set_picker_positions(np.asarray(pickers, dtype=float))
        self.physics.set_particles(particles)  # runs mj_forward, which places the pickers too
        return self._renderer.render(self.physics)

    def _observation(self) -> collections.OrderedDict:
        obs = self.task.get_observation(self.physics)
        if self._renderer is not None:
            obs["image"] = self._renderer.render(self.physics)
        return obs

    @property
    def num_pickers(self) -> int:
        return self.task.num_pickers

    @property
    def action_space(self):
        return self.task.action_space

    @property
    def variant(self) -> TaskVariant:
        return self.task.variant

    @property
    def step_count(self) -> int:
        return self._step_count

    def performance(self) -> float:
        """p(s_t) of the current state."""
        return self.task.performance(self.physics)

    @property
    def initial_performance(self) -> float:
        """p(s_0) of this episode."""
        return self.task.initial_performance

    def normalized_performance(self) -> float:
        """p̂(t) = (p(s_t) − p(s_0)) / (p_opt − p(s_0))."""
        return self.task.normalized_performance(self.physics)

    @property
    def last_pick_place(self):
        """What the last action grasped and how many physics steps it took."""
        return self.task.last_result


def make_env(task_config: AnyTaskConfig, num_pickers: int, seed: int = 0) -> PickPlaceEnv:
    """An environment for ``task_config`` with ``num_pickers`` pickers; ``seed`` seeds the
    sampler used when ``reset()`` is given no variant."""
    task = TASKS[task_config.task](task_config, num_pickers)
    physics = SimPhysics.build(task.build_xml(), num_pickers)
    return PickPlaceEnv(task, physics, VariantSampler(task_config, seed))
