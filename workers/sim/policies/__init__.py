"""Policies over a ``PickPlaceEnv``: the scripted teachers, the scripted one-picker demos and
random actions. A policy is ``policy(env, rng) -> action`` (normalized, shape (6k,)); scripted
ones read the true state from the env and ignore ``rng``.

Scripts are defined for the step they were written for (``env.step_count``); later steps get a
no-op action (picks where nothing can be grasped, so nothing moves).
"""

from workers.sim.policies.base import Policy, noop_action
from workers.sim.policies.one_picker import one_picker_policy
from workers.sim.policies.random_actions import random_action
from workers.sim.policies.rollout import Episode, run_episode
from workers.sim.policies.teachers import TEACHER_PICKERS, teacher_policy

__all__ = [
    "TEACHER_PICKERS",
    "Episode",
    "Policy",
    "noop_action",
    "one_picker_policy",
    "random_action",
    "run_episode",
    "teacher_policy",
]
