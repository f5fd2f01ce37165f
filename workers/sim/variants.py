"""Task variants and their seeded sampler.

A variant is everything that differs between episodes of one task config: the cloth's rotation
(and, for DryCloth, its offset from the plank), or the boxes' start positions. Variant ``index``
of sampler ``seed`` is drawn from its own generator ``default_rng([seed, index])``, so any shard
can draw any variant without drawing the ones before it.
"""

from __future__ import annotations

import functools
from itertools import permutations
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from workers.sim.config import ClothFoldConfig, DryClothConfig, ThreeBoxesConfig

_MAX_TRIES = 10_000


class TaskVariant(BaseModel):
    """One episode's initial conditions (JSON-serializable)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: Literal["cloth_fold", "dry_cloth", "three_boxes"]
    seed: int = 0
    index: int = 0
    cloth_rotation_deg: float = 0.0
    cloth_offset: tuple[float, float] = (0.0, 0.0)  # cloth centre (x, y) in the task frame
    box_starts: tuple[float, float, float] | None = None  # x of boxes 0, 1, 2 on the line


def default_variant(cfg: ClothFoldConfig | DryClothConfig | ThreeBoxesConfig) -> TaskVariant:
    """The un-randomized cloth variant (no rotation, the cloth at the centre of its ranges); for
    ThreeBoxes, variant 0 of seed 0 (box starts need the sampler's constraints)."""
    if isinstance(cfg, ThreeBoxesConfig):
        return VariantSampler(cfg, 0)(0)
    if isinstance(cfg, DryClothConfig):
        x, y = float(np.mean(cfg.cloth_x_range)), float(np.mean(cfg.cloth_y_range))
        return TaskVariant(task=cfg.task, cloth_offset=(x, y))
    return TaskVariant(task=cfg.task)


def box_move_order(starts: np.ndarray, goals: np.ndarray, clearance: float) -> list[int] | None:
    """An order to move boxes one at a time so that no box's goal is occupied when it moves.

    Box j's start blocks box i's goal when they are closer than ``clearance``; None if every
    order hits a blocked goal.
    """
    n = len(starts)
    for order in permutations(range(n)):
        where = np.array(starts, dtype=float)
        ok = True
        for i in order:
            others = [j for j in range(n) if j != i]
            if any(abs(where[j] - goals[i]) < clearance for j in others):
                ok = False
                break
            where[i] = goals[i]
        if ok:
            return list(order)
    return None


class VariantSampler:
    """Seeded sampler of one task config's variants: ``sampler(index)``."""

    def __init__(self, cfg: ClothFoldConfig | DryClothConfig | ThreeBoxesConfig, seed: int):
        self.cfg = cfg
        self.seed = int(seed)

    def __call__(self, index: int) -> TaskVariant:
        rng = np.random.default_rng([self.seed, int(index)])
        cfg = self.cfg
        common = dict(task=cfg.task, seed=self.seed, index=int(index))
        if isinstance(cfg, ClothFoldConfig):
            rot = rng.uniform(-cfg.rotation_deg, cfg.rotation_deg)
            off = rng.uniform(-cfg.translation, cfg.translation, size=2) if cfg.translation > 0 else np.zeros(2)
            return TaskVariant(**common, cloth_rotation_deg=float(rot), cloth_offset=(float(off[0]), float(off[1])))
        if isinstance(cfg, DryClothConfig):
            rot = rng.uniform(-cfg.rotation_deg, cfg.rotation_deg)
            x = rng.uniform(*cfg.cloth_x_range)
            y = rng.uniform(*cfg.cloth_y_range)
            return TaskVariant(**common, cloth_rotation_deg=float(rot), cloth_offset=(float(x), float(y)))
        return TaskVariant(**common, box_starts=self._box_starts(rng))

    def sample(self, count: int, start: int = 0) -> list[TaskVariant]:
        return [self(i) for i in range(start, start + count)]

    def _box_starts(self, rng: np.random.Generator) -> tuple[float, float, float]:
        assert isinstance(self.cfg, ThreeBoxesConfig)
        starts = sample_box_starts(self.cfg, rng)
        if starts is None:  # ThreeBoxesConfig refuses a config without any layout; this one has too few
            raise RuntimeError(f"no box layout satisfies the ThreeBoxes config's spacing constraints in {_MAX_TRIES} tries")
        return starts


@functools.lru_cache(maxsize=256)
def has_box_layout(cfg: ThreeBoxesConfig) -> bool:
    """Whether a seeded search finds any start layout (cached: a config is built many times, and
    one search takes milliseconds)."""
    return sample_box_starts(cfg, np.random.default_rng(0)) is not None


def sample_box_starts(cfg: ThreeBoxesConfig, rng: np.random.Generator) -> tuple[float, float, float] | None:
    """Start x of boxes 0, 1, 2 on the line: apart by a box and the gap, each far enough from
    its goal, and movable one at a time onto the goals; None if ``_MAX_TRIES`` draws find none."""
    goals = np.asarray(cfg.goals)
    spacing = cfg.boxes.size + cfg.min_box_gap
    for _ in range(_MAX_TRIES):
        s = rng.uniform(cfg.line_start, cfg.line_end, size=3)
        if min(abs(s[i] - s[j]) for i in range(3) for j in range(i + 1, 3)) < spacing:
            continue
        if np.any(np.abs(s - goals) < cfg.min_start_goal_distance):
            continue
        if box_move_order(s, goals, spacing) is None:
            continue
        return (float(s[0]), float(s[1]), float(s[2]))
    return None
