"""Measure the normalized performance of the scripted teachers, the one-picker demos and random
actions on each task (mean ± std over a few variants), like the paper's dataset table.

    .venv/bin/python -m workers.sim.measure --episodes 5 --resolution 16
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from workers.sim.config import TASK_NAMES, json_object, measuring_config, override_error
from workers.sim.env import make_env
from workers.sim.policies import TEACHER_PICKERS, one_picker_policy, random_action, run_episode, teacher_policy
from workers.sim.variants import VariantSampler

ONE_PICKER_HORIZON = 3
TEACHER_HORIZON = 1
#: the datasets' policies: the scripted teacher, the one-picker script (D_demo1p), random actions
POLICIES = ("teacher", "demo1p", "random")


def measure(task: str, which: str, episodes: int, resolution: int, seed: int, overrides: dict) -> dict:
    if which == "teacher":
        cfg = measuring_config(task, resolution, overrides, horizon=TEACHER_HORIZON)
        env, policy = make_env(cfg, TEACHER_PICKERS[task]), None
    else:
        cfg = measuring_config(task, resolution, overrides, horizon=ONE_PICKER_HORIZON)
        env = make_env(cfg, 1)
    sampler = VariantSampler(cfg, seed)
    rng = np.random.default_rng(seed)
    scores, walls = [], []
    for i in range(episodes):
        policy = teacher_policy(task) if which == "teacher" else one_picker_policy(task) if which == "demo1p" else random_action
        t0 = time.perf_counter()
        ep = run_episode(env, policy, sampler(i), rng)
        walls.append((time.perf_counter() - t0) / len(ep.actions))
        scores.append(ep.final_normalized)
    env.close()
    s = np.array(scores)
    return {"task": task, "policy": which, "mean": s.mean(), "std": s.std(), "min": s.min(), "wall_per_action": float(np.mean(walls))}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--resolution", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", nargs="*", choices=TASK_NAMES, default=list(TASK_NAMES))
    # a name outside the choices once measured random actions under it
    ap.add_argument("--policies", nargs="*", choices=POLICIES, default=list(POLICIES))
    ap.add_argument("--override", type=json_object, default={}, help='JSON merged into every task config, e.g. \'{"pickers": {"speed": 0.5}}\'')
    args = ap.parse_args(argv)
    if error := override_error(args.tasks, args.resolution, args.override):
        ap.error(error)
    print(f"| task | policy | p̂ mean ± std | min | s / action |  ({args.episodes} variants, seed {args.seed}, cloth {args.resolution}×{args.resolution})")
    print("| --- | --- | --- | --- | --- |")
    for task in args.tasks:
        for which in args.policies:
            r = measure(task, which, args.episodes, args.resolution, args.seed, args.override)
            print(f"| {task} | {which} | {r['mean']:.3f} ± {r['std']:.3f} | {r['min']:.3f} | {r['wall_per_action']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
