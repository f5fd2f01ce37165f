"""The trained dynamics model as a batched stand-in for the simulator: one call rolls a whole
CEM population of action sequences out from one start state.

The start state is shared by every candidate, so its encoding is computed once and broadcast;
from the second step on, each candidate has its own predicted state. The population goes through
in batches sized by candidates × particles, the size of the per-particle head's activations: on
the CPU the elementwise work between the matmuls is bound by memory traffic, so a batch whose
activations stay in cache is faster than a big one (and memory stays bounded on any device).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch

from workers.models.dynamics import DynamicsModel, ModelConfig, load_model

T = TypeVar("T")

#: Candidate-particles per batch on the CPU: 256 candidates of a 16x16 cloth. Population 16,000,
#: horizon 2, on this 2-core machine: 1.78 s at 256 candidates of 256 particles vs 2.25 s at 1,024;
#: 64 candidates of a 32x32 cloth 2.17 s vs 3.03 s at 256; three boxes 0.052 s at 21,845 vs
#: 0.135 s at 256 (the per-call overhead wins there).
CPU_BATCH_PARTICLES = 65_536
#: On CUDA a batch is one kernel launch per layer, so it pays to fill the device: 4,096
#: candidates of a 16x16 cloth.
CUDA_BATCH_PARTICLES = 1_048_576


def auto_chunk_size(num_particles: int, device: torch.device) -> int:
    """Candidates per batched call for states of ``num_particles`` on ``device``."""
    budget = CUDA_BATCH_PARTICLES if device.type == "cuda" else CPU_BATCH_PARTICLES
    return max(1, budget // num_particles)


def pick_device(device: str = "auto") -> torch.device:
    """``auto`` is CUDA when there is one, else the CPU."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(device)


class DynamicsPredictor:
    def __init__(self, model: DynamicsModel, chunk_size: int | None = None, threads: int | None = None):
        """``chunk_size``: candidates per batched call; None sizes it by ``auto_chunk_size``.
        ``threads``: batches predicted side by side on the CPU, each on one thread; None is
        torch's intra-op thread count at the time of the call (so a stage's ``torch_threads``
        bounds it). On CUDA the batches go one after the other."""
        self.model = model.eval()
        self.device = next(model.parameters()).device
        self.chunk_size = chunk_size or auto_chunk_size(model.cfg.num_particles, self.device)
        self.threads = threads

    @classmethod
    def load(cls, directory: str | Path, device: str = "auto", chunk_size: int | None = None,
             threads: int | None = None) -> DynamicsPredictor:
        """From a dynamics stage's output directory (``model.pt`` + ``model.json``)."""
        return cls(load_model(Path(directory), pick_device(device)), chunk_size=chunk_size, threads=threads)

    @property
    def num_particles(self) -> int:
        return self.model.cfg.num_particles

    @property
    def action_dim(self) -> int:
        return self.model.cfg.action_dim

    def rollout(self, start_particles: np.ndarray | torch.Tensor, actions: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """Start state (N, 3) and P action sequences (P, H, 6k), normalized ->
        predicted particles after each action (P, H, N, 3).

        NumPy in, NumPy out; a tensor in gives a tensor on this predictor's device (so a
        planner can score candidates there)."""
        out = torch.cat(self.map_rollouts(start_particles, actions, lambda _, predicted: predicted))
        return out if isinstance(start_particles, torch.Tensor) else out.cpu().numpy()

    def map_rollouts(self, start_particles: np.ndarray | torch.Tensor, actions: np.ndarray | torch.Tensor,
                     score: Callable[[torch.Tensor, torch.Tensor], T]) -> list[T]:
        """``rollout`` one batch at a time, each batch's actions and predictions (on this
        predictor's device, under inference mode) handed to ``score``; its results in batch
        order. The start state is encoded once for all of them. A planner scores each batch as
        it is predicted, so the whole population's predicted states never exist at once."""
        start = torch.as_tensor(start_particles, dtype=torch.float32, device=self.device)
        acts = torch.as_tensor(actions, dtype=torch.float32, device=self.device)
        n = self.num_particles
        if start.shape != (n, 3):
            raise ValueError(f"start_particles must have shape ({n}, 3), got {tuple(start.shape)}")
        if acts.ndim != 3 or acts.shape[-1] != self.action_dim:
            raise ValueError(f"actions must have shape (P, H, {self.action_dim}), got {tuple(acts.shape)}")
        with torch.inference_mode():
            encoded = self.model.encode(start[None])

        def one(chunk: torch.Tensor) -> T:
            with torch.inference_mode():  # thread-local: each batch enters it where it runs
                return score(chunk, self.model.rollout(start.expand(len(chunk), -1, -1), chunk, encoded))

        chunks = acts.split(self.chunk_size)
        workers = min(self.threads or torch.get_num_threads(), len(chunks)) if self.device.type == "cpu" else 1
        if workers <= 1:
            return [one(chunk) for chunk in chunks]
        return list(_single_threaded_pool(workers).map(one, chunks))


@functools.cache
def _single_threaded_pool(workers: int) -> ThreadPoolExecutor:
    """Threads whose torch ops each run on one thread (torch's thread count is per thread), so
    ``workers`` batches run side by side without oversubscribing the cores."""
    return ThreadPoolExecutor(workers, thread_name_prefix="dynamics", initializer=torch.set_num_threads, initargs=(1,))


def particle_picks(start: np.ndarray, population: int, horizon: int, cfg: ModelConfig,
                   rng: np.random.Generator) -> np.ndarray:
    """Random action sequences (population, horizon, 6k), float32, whose picks lie on particles of
    ``start`` (N, 3) and whose places are uniform: the simulator's random actions, for timing. A
    model with ``still_without_grasp`` skips its head where nothing is held, so uniform picks over
    the action space (almost all in the air) would time a model that does next to nothing."""
    actions = rng.uniform(-1, 1, (population, horizon, cfg.action_dim))
    low, high = np.asarray(cfg.action_low), np.asarray(cfg.action_high)
    picked = np.asarray(start)[rng.integers(len(start), size=(population, horizon, cfg.num_pickers))]
    actions[..., :3 * cfg.num_pickers] = (2 * (picked - low) / (high - low) - 1).reshape(population, horizon, -1)
    return actions.astype(np.float32)


def best_rollout_seconds(predictor: DynamicsPredictor, start: torch.Tensor, actions: torch.Tensor, repeats: int) -> float:
    """Fastest of `repeats` timed rollouts after one warm-up (the first calls allocate); on CUDA
    the clock waits for the device."""
    predictor.rollout(start, actions)
    best = float("inf")
    for _ in range(repeats):
        if predictor.device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        predictor.rollout(start, actions)
        if predictor.device.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t0)
    return best
