"""How far one consistent one-picker gesture folds a ClothFold cloth: a CEM search, in the true
simulator, over three-step scripts written in the cloth's own grid frame.

A policy that imitates demonstrations well ends up near one consistent gesture, so the best such
gesture tells what a ClothFold student could reach without any demo's luck. Each of the three
steps picks the grid point at (row, depth) of the moving half's edge (depth counts columns in
from it, both continuous: the point lies between particles), and lets go above its mirror across
the fold, moved along the edge and across the fold in the cloth's frame and raised. The shipped
one-picker script (`workers.sim.policies.one_picker`) is one point of this space: rows n/2, 0 and
n − 1, depth 0, no offsets, let go `place_height + one_picker_place_raise` up; the search starts there.

    .venv/bin/python -m workers.sim.gesture_search --variants 20 --offset 500 --population 32 --iterations 12
    .venv/bin/python -m workers.sim.gesture_search \
        --gesture '[[15, 0, -0.025, -0.03, 0.06], [0, 0, -0.01, 0.01, 0.02], [15, 0, 0, -0.025, 0.10]]'

Each gesture found or given is then scored on the demos' 20 variants (seed 0, 0-19, where D_demo1p
and D_student are measured) and on the evaluate stage's 100 held-out variants, next to the
shipped script.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

from workers.planning.optimizers import CEMConfig, optimize
from workers.sim.config import ClothFoldConfig, default_task_config
from workers.sim.env import PickPlaceEnv, make_env
from workers.sim.policies import run_episode
from workers.sim.policies.one_picker import cloth_fold_rows
from workers.sim.variants import TaskVariant, VariantSampler

STEPS = 3
#: Per step: row along the moving edge, depth in from it (columns), place offset along the edge
#: and across the fold (m), height of the release above the mirror point (m).
PARAMS = ("row", "depth", "along", "across", "height")
MAX_DEPTH = 4.0
MAX_OFFSET = 0.08
MAX_HEIGHT = 0.14
#: The first search distribution's standard deviation, in the normalized box [-1, 1].
INIT_STD = 0.4
ELITE_FRACTION = 0.2
#: The experiment files' teacher demos: seed 0's first 20 variants, where D_demo1p and D_student are measured.
DEMO_VARIANTS = 20


def bounds(resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(STEPS, 5) lower and upper bounds of the gesture parameters on an n x n cloth."""
    low = np.array([0.0, 0.0, -MAX_OFFSET, -MAX_OFFSET, 0.0])
    high = np.array([resolution - 1.0, MAX_DEPTH, MAX_OFFSET, MAX_OFFSET, MAX_HEIGHT])
    return np.tile(low, (STEPS, 1)), np.tile(high, (STEPS, 1))


def shipped_script(cfg: ClothFoldConfig) -> np.ndarray:
    """The one-picker script's gesture as parameters (STEPS, 5)."""
    height = cfg.place_height + cfg.one_picker_place_raise
    return np.array([[row, 0.0, 0.0, 0.0, height] for row in cloth_fold_rows(cfg.cloth.resolution)])


def _grid_point(positions: np.ndarray, grid: np.ndarray, depth: float, row: float) -> np.ndarray:
    """The bilinear point at continuous (column ``depth``, ``row``) of the particle grid."""
    n = grid.shape[0]
    c0, r0 = min(int(depth), n - 1), min(int(row), n - 1)
    c1, r1 = min(c0 + 1, n - 1), min(r0 + 1, n - 1)
    fc, fr = depth - c0, row - r0
    near = positions[grid[c0, r0]] * (1 - fr) + positions[grid[c0, r1]] * fr
    far = positions[grid[c1, r0]] * (1 - fr) + positions[grid[c1, r1]] * fr
    return near * (1 - fc) + far * fc


class Gesture:
    """A policy running one gesture (STEPS, 5); the cloth's frame is read at its first step, as
    the particles are at every step."""

    def __init__(self, params: np.ndarray):
        self.params = np.asarray(params, dtype=float).reshape(STEPS, len(PARAMS))
        self._axes: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, env: PickPlaceEnv, rng: np.random.Generator | None = None) -> np.ndarray:
        grid = env.task.grid(env.physics)  # grid[column, row]; column 0 is the moving half's edge
        p = env.physics.particles()
        n = grid.shape[0]
        if env.step_count == 0:
            self._axes = (_horizontal_unit(p[grid[:, -1]].mean(0) - p[grid[:, 0]].mean(0)),
                          _horizontal_unit(p[grid[-1, :]].mean(0) - p[grid[0, :]].mean(0)))
        along_axis, across_axis = self._axes
        row, depth, along, across, height = self.params[min(env.step_count, STEPS - 1)]
        pick = _grid_point(p, grid, depth, row)
        mirror = _grid_point(p, grid, n - 1 - depth, row)
        place = mirror + along * along_axis + across * across_axis
        place[2] = mirror[2] + height
        return env.action_space.encode(pick[None], place[None])


def _horizontal_unit(v: np.ndarray) -> np.ndarray:
    flat = np.array([v[0], v[1], 0.0])
    return flat / np.linalg.norm(flat)


_worker_env: PickPlaceEnv | None = None


def _open_env(cfg: ClothFoldConfig) -> None:
    global _worker_env
    _worker_env = make_env(cfg, 1)


def _mean_score(job: tuple[np.ndarray, Sequence[TaskVariant]]) -> float:
    params, variants = job
    return float(np.mean([run_episode(_worker_env, Gesture(params), v, None).final_normalized for v in variants]))


class GestureSearch:
    """Scores gestures on fixed variants in ``workers`` simulator processes (each with its own env)."""

    def __init__(self, cfg: ClothFoldConfig, workers: int):
        if cfg.horizon != STEPS:
            raise ValueError(f"a gesture has {STEPS} steps; the env's horizon is {cfg.horizon}")
        self.cfg = cfg
        self.low, self.high = bounds(cfg.cloth.resolution)
        self._pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_open_env,
                                         initargs=(cfg,))

    def __enter__(self) -> GestureSearch:
        return self

    def __exit__(self, *exc) -> None:
        self._pool.shutdown()

    def scores(self, gestures: np.ndarray, variants: Sequence[TaskVariant]) -> np.ndarray:
        """(P, STEPS, 5) gestures -> (P,) mean final p-hat over ``variants``."""
        return np.array(list(self._pool.map(_mean_score, [(g, variants) for g in gestures])))

    def per_variant(self, gesture: np.ndarray, variants: Sequence[TaskVariant]) -> np.ndarray:
        return np.array(list(self._pool.map(_mean_score, [(gesture, [v]) for v in variants])))

    def search(self, variants: Sequence[TaskVariant], population: int, iterations: int, seed: int = 0,
               progress: Callable[[int, float], None] | None = None):
        """CEM from the shipped script over [-1, 1]-normalized gestures: the best gesture found
        (STEPS, 5) and its mean p-hat on ``variants``. ``progress(iteration, best p-hat of it)``
        is called after each iteration."""
        scale = (self.high - self.low) / 2

        def gestures(x: np.ndarray) -> np.ndarray:
            return self.low + (x + 1.0) * scale

        iteration = itertools.count(1)

        def cost(x: np.ndarray) -> np.ndarray:
            scores = self.scores(gestures(x), variants)
            if progress is not None:
                progress(next(iteration), float(scores.max()))
            return -scores

        start = (shipped_script(self.cfg) - self.low) / scale - 1.0
        plan = optimize(CEMConfig(init_std=INIT_STD, elite_fraction=ELITE_FRACTION), cost, STEPS, len(PARAMS),
                        population, iterations, np.random.default_rng(seed), mean=start)
        return gestures(plan.actions), -plan.cost


def gesture(text: str) -> np.ndarray:
    """A command line's gesture (an argparse ``type``: its ValueError becomes a usage error)."""
    return np.asarray(json.loads(text), dtype=float)


def main(argv: list[str] | None = None) -> None:
    from workers.stages.evaluate import EvaluateConfig  # the held-out protocol the policies are scored on

    held = EvaluateConfig.model_fields
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=16)
    ap.add_argument("--variants", type=int, default=20, help="search variants (seed 0), from --offset")
    ap.add_argument("--offset", type=int, default=500, help="first search variant: away from the demos' 0-19")
    ap.add_argument("--population", type=int, default=32)
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gesture", type=gesture, help=f"score this gesture instead of searching: a JSON list of "
                                                       f"{STEPS} steps of [{', '.join(PARAMS)}]")
    args = ap.parse_args(argv)
    cfg = default_task_config("cloth_fold", horizon=STEPS, cloth={"resolution": args.resolution},
                              camera={"render": False})
    search_variants = VariantSampler(cfg, 0).sample(args.variants, args.offset)
    demos = VariantSampler(cfg, 0).sample(DEMO_VARIANTS)
    per_seed, offset = held["episodes_per_seed"].default, held["variant_offset"].default
    held_out = [v for s in held["seeds"].default for v in VariantSampler(cfg, s).sample(per_seed, offset)]
    gestures = {"the shipped one-picker script": shipped_script(cfg)}
    if args.gesture is not None:
        given = args.gesture
        if given.shape != (STEPS, len(PARAMS)):
            ap.error(f"--gesture must be {STEPS} steps of {len(PARAMS)} numbers ({', '.join(PARAMS)}), "
                     f"got shape {given.shape}")
        low, high = bounds(args.resolution)
        if np.any(given < low) or np.any(given > high):
            ap.error(f"--gesture lies outside the search's bounds: low {low[0].tolist()}, high {high[0].tolist()}")
        gestures["the given gesture"] = given
    with GestureSearch(cfg, args.workers) as search:
        if args.gesture is None:
            best, score = search.search(search_variants, args.population, args.iterations, args.seed,
                                        lambda i, top: print(f"iteration {i}/{args.iterations}: best p-hat {top:.3f}",
                                                             flush=True))
            print(f"best gesture on the {args.variants} search variants: p-hat {score:.3f}")
            print("  " + json.dumps(np.round(best, 4).tolist()))
            gestures["the best gesture"] = best
        for name, params in gestures.items():
            for where, variants in ((f"the demos' {DEMO_VARIANTS} variants (seed 0, from 0)", demos),
                                    (f"{len(held_out)} held-out variants (the evaluate stage's)", held_out)):
                s = search.per_variant(params, variants)
                print(f"{name}, {where}: {s.mean():.3f} ± {s.std():.3f}")


if __name__ == "__main__":
    main()
