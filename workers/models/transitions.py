"""Random-data episodes in scratch files of fixed-size records, so training never holds the
dataset in memory.

The paper's dataset (60,000 transitions of 6,400 particles) is about 14 GB as float32. The
trajectory reader streams one episode at a time; each is appended as one record to flat files in
a scratch directory, and a minibatch reads just its own records. They are read, not mapped: the
kernel's page cache may keep the file, but the process holds one batch, so its resident memory
says what training needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workers.trajlog import PARTICLES_TOPIC, TrajectoryReader

PARTICLES_FILE = "particles.f32"
ACTIONS_FILE = "actions.f32"
_ITEM_BYTES = np.dtype(np.float32).itemsize


class EpisodeRecords:
    """A file of float32 records of one shape, one per episode, indexed like an array's first
    axis (an int, or an array of ints) and read from disk at each access."""

    def __init__(self, path: Path, count: int, record_shape: tuple[int, ...]):
        self.path = path
        self.shape = (count, *record_shape)
        self._size = int(np.prod(record_shape))

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape)) * _ITEM_BYTES

    def __getitem__(self, index: int | np.ndarray) -> np.ndarray:
        if np.ndim(index) == 0:
            return self._read(int(index))
        return np.stack([self._read(int(i)) for i in index]) if len(index) else np.empty((0, *self.shape[1:]), np.float32)

    def _read(self, i: int) -> np.ndarray:
        if not 0 <= i < self.shape[0]:
            raise IndexError(f"episode {i} out of range for {self.shape[0]} episodes")
        flat = np.fromfile(self.path, np.float32, count=self._size, offset=i * self._size * _ITEM_BYTES)
        return flat.reshape(self.shape[1:])


@dataclass(frozen=True)
class EpisodeArrays:
    """``particles`` (E, H+1, N, 3) and ``actions`` (E, H, 6k), float32: records on disk (or,
    for small data, any arrays of those shapes)."""

    particles: EpisodeRecords | np.ndarray
    actions: EpisodeRecords | np.ndarray
    task: str

    @property
    def num_episodes(self) -> int:
        return self.particles.shape[0]

    @property
    def horizon(self) -> int:
        return self.actions.shape[1]

    @property
    def num_particles(self) -> int:
        return self.particles.shape[2]

    @property
    def nbytes(self) -> int:
        return self.particles.nbytes + self.actions.nbytes


def stream_to_records(mcap_path: Path, scratch: Path) -> EpisodeArrays:
    """Every complete episode of a trajectory file into record files under ``scratch``.
    Episodes must share one horizon, particle count and action size (one random_data stage's
    episodes do)."""
    shape: tuple[tuple[int, ...], tuple[int, ...]] | None = None
    count = 0
    with TrajectoryReader(mcap_path, topics={PARTICLES_TOPIC}) as reader, \
            open(scratch / PARTICLES_FILE, "wb") as pf, open(scratch / ACTIONS_FILE, "wb") as af:
        task = reader.metadata.get("task", "")
        for ep in reader.episodes(include_incomplete=False):
            if ep.particles is None:
                raise ValueError(f"{mcap_path}: episode {ep.index} has no {PARTICLES_TOPIC}")
            this = (ep.particles.shape, ep.actions.shape)
            if shape is None:
                shape = this
            elif this != shape:
                raise ValueError(f"{mcap_path}: episode {ep.index} has particles {this[0]} and actions {this[1]}, "
                                 f"the first episode {shape[0]} and {shape[1]}")
            pf.write(np.ascontiguousarray(ep.particles, dtype=np.float32).tobytes())
            af.write(np.ascontiguousarray(ep.actions, dtype=np.float32).tobytes())
            count += 1
        if reader.truncated:  # a published dataset is whole: training on part of it would hide that
            raise ValueError("; ".join(reader.warnings))
    if shape is None:
        raise ValueError(f"{mcap_path} holds no complete episode")
    return EpisodeArrays(EpisodeRecords(scratch / PARTICLES_FILE, count, shape[0]),
                         EpisodeRecords(scratch / ACTIONS_FILE, count, shape[1]), task)


def split_episodes(num_episodes: int, val_fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Sorted (train, validation) episode indices; at least one episode on each side."""
    if num_episodes < 2:
        raise ValueError(f"need at least 2 episodes to hold some out, got {num_episodes}")
    n_val = min(max(1, round(val_fraction * num_episodes)), num_episodes - 1)
    order = rng.permutation(num_episodes)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def iter_batches(indices: np.ndarray, batch_size: int, rng: np.random.Generator | None = None):
    """Episode indices in batches, shuffled when ``rng`` is given; each batch sorted, so it
    reads the record files front to back."""
    order = rng.permutation(indices) if rng is not None else indices
    for start in range(0, len(order), batch_size):
        yield np.sort(order[start:start + batch_size])
