"""Batched prediction of a planning population from one start state."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from tests.models.conftest import random_batch, small_config
from workers.models.dynamics import DynamicsModel, save_model
from workers.models.predictor import (CPU_BATCH_PARTICLES, CUDA_BATCH_PARTICLES, DynamicsPredictor, auto_chunk_size,
                                      particle_picks)


@pytest.fixture
def predictor(tmp_path) -> DynamicsPredictor:
    torch.manual_seed(0)
    save_model(DynamicsModel(small_config()), tmp_path)
    return DynamicsPredictor.load(tmp_path, device="cpu", chunk_size=4)


def population(predictor: DynamicsPredictor, size: int = 10, horizon: int = 3):
    particles, _ = random_batch(predictor.model.cfg, batch=1)
    rng = np.random.default_rng(0)
    return particles[0, 0].numpy(), rng.uniform(-1, 1, (size, horizon, predictor.action_dim)).astype(np.float32)


def test_rollout_shape_and_types(predictor):
    start, actions = population(predictor)
    out = predictor.rollout(start, actions)
    assert isinstance(out, np.ndarray) and out.shape == (10, 3, predictor.num_particles, 3)
    tensor_out = predictor.rollout(torch.from_numpy(start), torch.from_numpy(actions))
    assert isinstance(tensor_out, torch.Tensor) and tensor_out.device == predictor.device
    np.testing.assert_allclose(tensor_out.numpy(), out)


def test_batched_prediction_equals_one_at_a_time(predictor):
    start, actions = population(predictor)  # 10 candidates in chunks of 4: chunking is covered too
    batched = predictor.rollout(start, actions)
    for i in range(len(actions)):
        np.testing.assert_allclose(batched[i], predictor.rollout(start, actions[i:i + 1])[0], atol=1e-5, rtol=1e-5)


def test_encoding_the_start_once_changes_nothing(predictor):
    start, actions = population(predictor)
    with torch.no_grad():
        expected = predictor.model.rollout(torch.from_numpy(start).expand(len(actions), -1, -1), torch.from_numpy(actions))
    np.testing.assert_allclose(predictor.rollout(start, actions), expected.numpy(), atol=1e-5, rtol=1e-5)


def test_wrong_shapes_are_refused(predictor):
    start, actions = population(predictor)
    with pytest.raises(ValueError, match="start_particles"):
        predictor.rollout(start[:-1], actions)
    with pytest.raises(ValueError, match="actions"):
        predictor.rollout(start, actions[..., :-1])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu(tmp_path, predictor):
    start, actions = population(predictor)
    save_model(predictor.model, tmp_path / "m")
    gpu = DynamicsPredictor.load(tmp_path / "m", device="cuda")
    np.testing.assert_allclose(gpu.rollout(start, actions), predictor.rollout(start, actions), atol=1e-4, rtol=1e-4)


def test_default_chunk_is_sized_by_particles(tmp_path):
    model = DynamicsModel(small_config())
    n = model.cfg.num_particles
    assert DynamicsPredictor(model).chunk_size == CPU_BATCH_PARTICLES // n
    assert auto_chunk_size(256, torch.device("cpu")) == 256  # a 16x16 cloth
    assert auto_chunk_size(256, torch.device("cuda")) == CUDA_BATCH_PARTICLES // 256 > 256
    assert auto_chunk_size(10 * CPU_BATCH_PARTICLES, torch.device("cpu")) == 1  # never empty
    assert DynamicsPredictor(model, chunk_size=7).chunk_size == 7


def test_batches_are_scored_in_order_and_make_up_the_rollout(predictor):
    start, actions = population(predictor)  # 10 candidates in batches of 4
    batches = predictor.map_rollouts(start, actions, lambda chunk, predicted: (chunk.clone(), predicted.clone()))
    assert [len(chunk) for chunk, _ in batches] == [4, 4, 2]
    assert not torch.is_inference_mode_enabled()  # scoring in inference mode does not leak out
    np.testing.assert_allclose(torch.cat([chunk for chunk, _ in batches]).numpy(), actions)
    np.testing.assert_allclose(torch.cat([p for _, p in batches]).numpy(), predictor.rollout(start, actions))


@pytest.mark.parametrize("threads", [2, 3])
def test_batches_side_by_side_on_threads_give_the_serial_result(predictor, threads):
    start, actions = population(predictor, size=23)  # 6 batches of 4 (the last one 3)
    predictor.threads = 1
    serial = predictor.rollout(start, actions)
    main_threads = torch.get_num_threads()
    predictor.threads = threads
    names = predictor.map_rollouts(start, actions, lambda *_: threading.current_thread().name)
    assert all(name.startswith("dynamics") for name in names)  # they did run on the pool
    np.testing.assert_allclose(predictor.rollout(start, actions), serial, atol=1e-6, rtol=1e-6)
    assert torch.get_num_threads() == main_threads  # the pool's one-thread setting is its threads' own


def test_timing_actions_pick_on_the_start_states_particles():
    """The throughput figures time actions that grasp something, as the simulator's random ones
    do: every pick of every step lies on a particle of the start state, every place is spread."""
    cfg = small_config(num_pickers=2, grasp_radius=0.05)
    particles, _ = random_batch(cfg, batch=1)
    start = particles[0, 0].numpy()
    actions = particle_picks(start, 50, 3, cfg, np.random.default_rng(0))
    assert actions.shape == (50, 3, 12) and actions.dtype == np.float32
    low, high = np.asarray(cfg.action_low), np.asarray(cfg.action_high)
    picks = low + (actions[..., :6].reshape(-1, 3) + 1) / 2 * (high - low)
    assert np.linalg.norm(picks[:, None] - start[None], axis=-1).min(axis=1).max() < 1e-6
    assert actions[..., 6:].std() > 0.4
