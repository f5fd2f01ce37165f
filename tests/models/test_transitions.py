"""Random-data episodes streamed into record files and read back by episode."""

from __future__ import annotations

import numpy as np
import pytest

from workers.models.transitions import iter_batches, split_episodes, stream_to_records
from workers.trajlog import TrajectoryWriter


def write(path, episodes):
    with TrajectoryWriter(path, task="cloth_fold", source="random") as w:
        for i, (particles, actions) in enumerate(episodes):
            w.begin_episode(i, num_pickers=1, variant={})
            for t in range(len(actions)):
                w.observe(particles=particles[t], image=np.zeros((2, 2, 3), np.uint8))
                w.step(actions[t], reward=0.0, performance=0.0, normalized_performance=0.0)
            w.observe(particles=particles[-1])
            w.end_episode(performance=0.0, normalized_performance=0.0)


def test_episodes_stream_into_records_read_by_index(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [(rng.normal(size=(4, 5, 3)).astype(np.float32), rng.uniform(-1, 1, (3, 6)).astype(np.float32))
                for _ in range(3)]
    write(tmp_path / "e.mcap", episodes)
    (tmp_path / "scratch").mkdir()
    data = stream_to_records(tmp_path / "e.mcap", tmp_path / "scratch")
    assert data.particles.shape == (3, 4, 5, 3) and data.nbytes == (3 * 4 * 5 * 3 + 3 * 3 * 6) * 4
    assert data.task == "cloth_fold" and data.horizon == 3 and data.num_particles == 5
    for i, (p, a) in enumerate(episodes):
        np.testing.assert_array_equal(data.particles[i], p)
        np.testing.assert_array_equal(data.actions[i], a)
    np.testing.assert_array_equal(data.particles[np.array([0, 2])], np.stack([episodes[0][0], episodes[2][0]]))
    with pytest.raises(IndexError):
        data.particles[3]


def test_episodes_of_different_shapes_are_refused(tmp_path):
    write(tmp_path / "e.mcap", [(np.zeros((4, 5, 3), np.float32), np.zeros((3, 6), np.float32)),
                                (np.zeros((3, 5, 3), np.float32), np.zeros((2, 6), np.float32))])
    with pytest.raises(ValueError, match="episode 1"):
        stream_to_records(tmp_path / "e.mcap", tmp_path)


def test_the_split_is_by_episode_and_keeps_both_sides():
    train, val = split_episodes(10, 0.2, np.random.default_rng(0))
    assert len(val) == 2 and sorted([*train, *val]) == list(range(10))
    train, val = split_episodes(2, 0.01, np.random.default_rng(0))
    assert len(train) == len(val) == 1
    batches = list(iter_batches(np.arange(7), 3, np.random.default_rng(0)))
    assert [len(b) for b in batches] == [3, 3, 1] and all(list(b) == sorted(b) for b in batches)
    assert sorted(np.concatenate(batches)) == list(range(7))
