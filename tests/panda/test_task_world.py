"""The task's world with the Panda in it: a variant's state goes in from the training env and
comes back out unchanged, and the camera sees what the training camera saw."""

from __future__ import annotations

import numpy as np
import pytest

from workers.panda.config import SimDriverConfig
from workers.panda.task_world import TaskWorldDriver
from workers.sim import default_task_config, make_env


@pytest.mark.parametrize("task, overrides", [("three_boxes", {}), ("cloth_fold", {"cloth": {"resolution": 16}})])
def test_a_variant_goes_in_and_comes_back_out(task, overrides):
    cfg = default_task_config(task, **overrides)
    with make_env(cfg, 1) as env, TaskWorldDriver(cfg, SimDriverConfig()) as world:
        ts = env.reset(env.sampler(100_000))
        before = env.task.objects(env.physics)
        world.load(env)
        assert world.objects() == pytest.approx(before, abs=1e-9)
        env.reset(env.sampler(100_001))  # something else in the env, then the world's state back
        env.reset(env.sampler(100_000))
        world.store(env)
        assert env.task.objects(env.physics) == pytest.approx(before, abs=1e-9)
        assert env.normalized_performance() == pytest.approx(0.0, abs=1e-9)
        if task == "three_boxes":
            # The arm at home stays out of the training camera's view of the boxes.
            image = world.render(cfg.camera.width, cfg.camera.height)
            assert np.abs(image.astype(int) - ts.observation["image"]).mean() < 1.0


def test_a_closing_grasp_holds_the_nearest_particle():
    from workers.panda.messages import GripperCommand

    cfg = default_task_config("cloth_fold", cloth={"resolution": 16})
    with make_env(cfg, 1) as env, TaskWorldDriver(cfg, SimDriverConfig()) as world:
        env.reset(env.sampler(0))
        world.load(env)
        grasp = GripperCommand(robot="panda", source="t", seq=1, mode="grasp", width=0.0, speed=0.1, force=20.0)
        world.apply_gripper_command(grasp)
        assert world.held_particle is None  # the TCP at home is far above the cloth
        # The whole cloth lifted so that particle 0 is just under the TCP (the fingers are closed
        # already: this grasp takes a few steps), then grasped: that particle is held, and follows.
        c = world._cloth
        shift = world.tcp_position() - np.array([0.0, 0.0, 0.01]) - world.particles()[0]
        world.data.qpos[c["qpos"]] += shift
        world.apply_gripper_command(grasp)
        assert world.held_particle == 0 and world.gripper_state().grasped
        world.step_idle(0.2)
        assert np.linalg.norm(world.particles()[0] - world.tcp_position()) < 0.015
        world.apply_gripper_command(grasp.model_copy(update={"mode": "move", "width": 0.08, "seq": 2}))
        assert world.held_particle is None and not world.data.eq_active[c["eq"]]
