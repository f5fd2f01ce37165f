"""Each task builds, resets from a variant and steps with the dm_env API."""

import dm_env
import numpy as np
import pytest

from workers.sim.policies import noop_action, random_action

TASKS = ["cloth_fold", "dry_cloth", "three_boxes"]


@pytest.mark.parametrize("task", TASKS)
def test_builds_and_steps(make_small_env, task):
    env = make_small_env(task, num_pickers=2, horizon=2)
    spec = env.observation_spec()
    assert list(spec) == ["particles", "pickers", "state", "image"]
    n = 3 if task == "three_boxes" else 100
    m = 3 if task == "three_boxes" else 4
    assert spec["particles"].shape == (n, 3)
    assert spec["pickers"].shape == (2, 3)
    assert spec["state"].shape == (3 * m + 6,)
    assert spec["image"].shape == (32, 32, 3) and spec["image"].dtype == np.uint8
    assert env.action_spec().shape == (12,)

    ts = env.reset(env.sampler(0))
    assert ts.step_type == dm_env.StepType.FIRST and ts.reward is None
    for key, s in spec.items():
        assert ts.observation[key].shape == s.shape and ts.observation[key].dtype == s.dtype, key
    rng = np.random.default_rng(0)
    ts = env.step(random_action(env, rng))
    assert ts.step_type == dm_env.StepType.MID and np.isfinite(ts.reward)
    assert ts.reward == pytest.approx(env.performance())
    ts = env.step(random_action(env, rng))
    assert ts.last() and ts.discount == 1.0  # truncated at the horizon
    assert np.all(np.isfinite(ts.observation["particles"]))
    assert env.step(noop_action(env)).first()  # stepping past the end starts a new episode


@pytest.mark.parametrize("task", TASKS)
def test_image_is_rendered(make_small_env, task):
    env = make_small_env(task, camera={"width": 24, "height": 16})
    img = env.reset(env.sampler(1)).observation["image"]
    assert img.shape == (16, 24, 3) and img.dtype == np.uint8
    assert img.std() > 5  # not blank: the objects stand out from the ground
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 2  # ground and object


def test_no_image_when_rendering_is_off(make_small_env):
    env = make_small_env("three_boxes", camera={"render": False})
    assert "image" not in env.observation_spec()
    assert "image" not in env.reset().observation


def test_reset_without_variant_draws_from_the_seeded_sampler(make_small_env):
    env = make_small_env("dry_cloth", seed=5)
    env.reset()
    assert env.variant == env.sampler(0) and env.variant.seed == 5
    env.reset()
    assert env.variant == env.sampler(1)


def test_variant_of_another_task_is_refused(make_small_env):
    a = make_small_env("cloth_fold")
    b = make_small_env("three_boxes")
    with pytest.raises(ValueError):
        a.reset(b.sampler(0))


def test_cloth_variant_places_the_cloth(make_small_env):
    env = make_small_env("dry_cloth")
    v = env.sampler(2)
    p = env.reset(v).observation["particles"]
    assert np.allclose(p[:, :2].mean(axis=0), v.cloth_offset, atol=1e-3)
    c = env.task.key_points(env.physics)
    edge = c[2] - c[0]  # corner (n-1, 0) minus corner (0, 0): the grid's x axis, rotated
    assert np.degrees(np.arctan2(edge[1], edge[0])) == pytest.approx(v.cloth_rotation_deg, abs=0.5)
    assert np.allclose(p[:, 2], p[0, 2], atol=2e-3)  # flat on the ground
