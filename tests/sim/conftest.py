"""Shared fixtures of the simulation tests: small cloths so each test stays within seconds."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from workers.sim import default_task_config, make_env  # noqa: E402

#: Cloth resolution of the fast tests (the rail is thicker than this grid's particle spacing).
SMALL = 10


def small_config(task: str, **overrides):
    if task != "three_boxes":
        overrides.setdefault("cloth", {"resolution": SMALL})
    return default_task_config(task, **overrides)


@pytest.fixture
def make_small_env():
    envs = []

    def _make(task: str, num_pickers: int = 1, seed: int = 0, **overrides):
        env = make_env(small_config(task, **overrides), num_pickers, seed=seed)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()
