"""A dataset re-simulated from its log: unmoved it scores what it logged, moved it scores less."""

import numpy as np
import pytest

from workers.context import StageContext
from workers.sim import default_task_config
from workers.sim.robustness import moved, robustness
from workers.stages.base import Shard
from workers.stages.datagen import EPISODES_FILE, Demo1p, EpisodesConfig
from workers.trajlog import TrajectoryReader


def test_every_point_moves_the_distance_horizontally(make_small_env):
    env = make_small_env("three_boxes", num_pickers=2)
    action = np.zeros(12)
    out = moved(env, action, 0.02, np.random.default_rng(0))
    before, after = (np.concatenate(env.action_space.decode(a)) for a in (action, out))
    np.testing.assert_allclose(np.linalg.norm((after - before)[:, :2], axis=1), 0.02, rtol=1e-9)
    np.testing.assert_array_equal(after[:, 2], before[:, 2])
    assert len({tuple(d) for d in np.round(after - before, 9)}) == 4  # each point its own direction


@pytest.mark.parametrize("points", ["pick", "place"])
def test_only_the_chosen_points_move(make_small_env, points):
    env = make_small_env("three_boxes", num_pickers=2)
    action = np.zeros(12)
    out = moved(env, action, 0.02, np.random.default_rng(0), points)
    (picks, places), (new_picks, new_places) = (env.action_space.decode(a) for a in (action, out))
    still, shifted = ((places, new_places), (picks, new_picks)) if points == "pick" else ((picks, new_picks), (places, new_places))
    np.testing.assert_allclose(still[1], still[0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm((shifted[1] - shifted[0])[:, :2], axis=1), 0.02, rtol=1e-9)


def test_an_unknown_choice_of_points_is_refused(make_small_env):
    with pytest.raises(ValueError, match="points must be one of"):
        moved(make_small_env("three_boxes", num_pickers=1), np.zeros(6), 0.01, np.random.default_rng(0), "picks")


def logged_demo1p(out, env, episodes: int) -> list:
    """Scripted one-picker episodes, logged by the demo1p stage and read back."""
    cfg = EpisodesConfig(env=env, episodes=episodes)
    ctx = StageContext(config=cfg, seed=0, run_id="r", stage="demo1p", job_id="j", output_dir=out, inputs={},
                       input_metrics={}, shard=Shard(0, 1, {"start": 0, "stop": episodes}))
    Demo1p(cfg).run(ctx)
    with TrajectoryReader(out / EPISODES_FILE) as reader:
        return list(reader.episodes())


@pytest.fixture(scope="module")
def box_demos(tmp_path_factory) -> list:
    return logged_demo1p(tmp_path_factory.mktemp("demo1p"), default_task_config("three_boxes"), 3)


def test_a_replayed_dataset_scores_its_log_unmoved_and_less_moved(box_demos):
    result = robustness(box_demos, [0.0, 0.03], draws=2)
    logged = np.stack([ep.normalized_performance for ep in box_demos])
    assert result[0.0].shape == logged.shape and result[0.03].shape == (2 * len(box_demos), logged.shape[1])
    np.testing.assert_allclose(result[0.0], logged, atol=1e-3)  # boxes: float32 actions change nothing that counts
    assert result[0.03][:, -1].mean() < logged[:, -1].mean() - 0.05  # every box set down 3 cm from its goal


def test_a_logged_cloth_episode_replays_to_itself(tmp_path):
    """The simulator executes actions at the log's float32 precision: a fold replayed from its
    log lands where it landed (executed at float64, it moved with the rounding)."""
    episodes = logged_demo1p(tmp_path, default_task_config("cloth_fold", cloth={"resolution": 10}), 4)
    logged = np.stack([ep.normalized_performance for ep in episodes])
    np.testing.assert_array_equal(robustness(episodes, [0.0], draws=1)[0.0], logged)
