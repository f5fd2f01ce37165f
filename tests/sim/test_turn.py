"""Turned copies of logged episodes (`workers.sim.turn`): a ClothFold episode turned about the
vertical is close to what the simulator does in the turned variant, drawn by the same camera."""

from __future__ import annotations

import numpy as np
import pytest

from tests.sim.conftest import small_config
from workers.sim import make_env
from workers.sim.policies import teacher_policy
from workers.sim.turn import turn_points, turned_copies, turned_episode
from workers.sim.variants import TaskVariant
from workers.stages.datagen import log_observation
from workers.trajlog import TrajectoryReader, TrajectoryWriter


def logged_teacher_episode(tmp_path, task: str, variant_index: int = 3):
    """One scripted teacher episode through the trajectory log and back, as the dmfd stage reads
    its demonstrations."""
    cfg = small_config(task, horizon=1)
    path = tmp_path / f"{task}.mcap"
    with make_env(cfg, 2) as env, TrajectoryWriter(path, task=task, source="teacher") as log:
        variant = env.sampler(variant_index)
        ts = env.reset(variant)
        log.begin_episode(0, num_pickers=2, variant=variant.model_dump(mode="json"), seed=0, morphology="2 pickers")
        log_observation(log, ts.observation)
        action = teacher_policy(task)(env, np.random.default_rng(0))
        ts = env.step(action)
        log.step(action, reward=float(ts.reward), performance=env.performance(),
                 normalized_performance=env.normalized_performance())
        log_observation(log, ts.observation)
        log.end_episode(performance=env.performance(), normalized_performance=env.normalized_performance())
    with TrajectoryReader(path) as reader:
        (episode,) = list(reader.episodes())
    return cfg, episode


def test_turn_points_turns_about_the_vertical_through_the_centre():
    centre = np.array([1.0, 2.0])
    p = np.array([[2.0, 2.0, 0.3], [1.0, 3.0, 0.1]])
    np.testing.assert_allclose(turn_points(p, centre, 90.0), [[1.0, 3.0, 0.3], [0.0, 2.0, 0.1]], atol=1e-12)
    np.testing.assert_allclose(turn_points(turn_points(p, centre, 33.0), centre, -33.0), p, atol=1e-12)


def test_a_turned_cloth_fold_episode_is_what_the_simulator_does_in_the_turned_variant(tmp_path):
    cfg, episode = logged_teacher_episode(tmp_path, "cloth_fold")
    with make_env(cfg, 2) as env:
        same = turned_episode(episode, env, 0.0)
        assert np.abs(same.images.astype(int) - episode.images.astype(int)).max() <= 1  # the camera draws it again
        np.testing.assert_allclose(same.actions, episode.actions, atol=1e-6)

        turned = turned_episode(episode, env, 15.0)
        assert turned.variant["cloth_rotation_deg"] == pytest.approx(episode.variant["cloth_rotation_deg"] + 15.0)
        np.testing.assert_array_equal(turned.normalized_performance, episode.normalized_performance)

        # the simulator in the turned variant, from the turned action
        ts = env.reset(TaskVariant(**turned.variant))
        np.testing.assert_allclose(ts.observation["particles"], turned.particles[0], atol=2e-3)
        drawn, simulated, before = (im.astype(int) for im in (turned.images[0], ts.observation["image"], episode.images[0]))
        assert np.abs(drawn - simulated).mean() < 0.2 * np.abs(before - simulated).mean()
        ts = env.step(turned.actions[0])
        moved = np.linalg.norm(turned.particles[1] - turned.particles[0], axis=1).mean()
        apart = np.linalg.norm(ts.observation["particles"] - turned.particles[1], axis=1).mean()
        assert apart < 0.25 * moved, f"the turned fold lands {apart * 1e3:.1f} mm from the simulated one ({moved * 1e3:.0f} mm of motion)"
        assert env.normalized_performance() == pytest.approx(float(turned.final_normalized_performance), abs=0.1)


def test_copies_keep_the_cloths_turn_in_the_variants_range_and_drop_actions_out_of_bounds(tmp_path):
    cfg, episode = logged_teacher_episode(tmp_path, "cloth_fold")
    with make_env(cfg, 2) as env:
        copies = turned_copies([episode], env, 6, 90.0, np.random.default_rng(0))
        assert 0 < len(copies) <= 6
        assert all(abs(c.variant["cloth_rotation_deg"]) <= cfg.rotation_deg + 1e-9 for c in copies)
        space = env.action_space
        edge = episode.actions.copy()
        edge[0, :3] = space.to_normalized(np.array([0.49, 0.3, 0.01]))  # a pick at the bound's edge turns out of it
        assert turned_episode(type(episode)(**{**episode.__dict__, "actions": edge}), env, 40.0) is None


def test_a_task_whose_scene_fixes_a_direction_is_not_turned(tmp_path):
    cfg, episode = logged_teacher_episode(tmp_path, "dry_cloth")
    with make_env(cfg, 2) as env, pytest.raises(ValueError, match="fixes a direction"):
        turned_episode(episode, env, 10.0)
