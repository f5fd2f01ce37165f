"""How rough a task's transition map is: move a random action's place point by a millimetre and
measure how far the simulated outcome moves. A forward model learns this map from a finite set of
random transitions; where a 1 mm change of the action moves the cloth by centimetres, its held-out
error cannot come near zero (docs/dynamics.md sets the two side by side).

    .venv/bin/python -m workers.sim.sensitivity --tasks cloth_fold dry_cloth three_boxes --transitions 40
    .venv/bin/python -m workers.sim.sensitivity --tasks cloth_fold --override '{"physics": {"cone": "elliptic"}}'
"""

from __future__ import annotations

import argparse

import numpy as np

from workers.sim.config import json_object, measuring_config, override_error
from workers.sim.env import PickPlaceEnv, make_env
from workers.sim.policies import random_action

#: Random actions drawn per transition wanted before giving up (random picks miss now and then).
TRIES_PER_TRANSITION = 10


def outcome_spread(env: PickPlaceEnv, transitions: int, shift: float, seed: int = 0,
                   variant_offset: int = 1000) -> dict[str, float]:
    """Over ``transitions`` random first actions that grasp something: the mean distance (m) per
    particle between the outcome of the action and of the same action with its place point moved
    ``shift`` m in a random horizontal direction, and the mean motion of the first."""
    rng = np.random.default_rng(seed)
    space = env.action_space
    spreads, motions = [], []
    for i in range(TRIES_PER_TRANSITION * transitions):
        if len(spreads) == transitions:
            break
        variant = env.sampler(variant_offset + i)
        start = env.reset(variant).observation["particles"]
        action = random_action(env, rng)
        outcome = env.step(action).observation["particles"]
        if all(g is None for g in env.last_pick_place.grasped):
            continue  # a missed pick moves nothing
        motion = float(np.linalg.norm(outcome - start, axis=-1).mean())
        picks, places = space.decode(action)
        direction = rng.normal(size=2)
        places[0, :2] += shift * direction / np.linalg.norm(direction)
        env.reset(variant)
        moved = env.step(space.encode(picks, places)).observation["particles"]
        spreads.append(float(np.linalg.norm(moved - outcome, axis=-1).mean()))
        motions.append(motion)
    if len(spreads) < transitions:
        raise RuntimeError(f"only {len(spreads)} of {TRIES_PER_TRANSITION * transitions} random actions grasped anything "
                           f"(wanted {transitions})")
    return {"spread": float(np.mean(spreads)), "spread_median": float(np.median(spreads)),
            "motion": float(np.mean(motions)), "transitions": len(spreads)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="*", default=["cloth_fold", "dry_cloth", "three_boxes"])
    ap.add_argument("--transitions", type=int, default=40)
    ap.add_argument("--shift", type=float, default=1e-3, help="m the place point moves")
    ap.add_argument("--resolution", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--override", type=json_object, default={},
                    help='JSON merged into every task config, e.g. \'{"physics": {"cone": "elliptic"}}\'')
    args = ap.parse_args(argv)
    if error := override_error(args.tasks, args.resolution, args.override):
        ap.error(error)
    print(f"| task | place moved | outcomes apart: mean (median) | motion | share |  ({args.transitions} random "
          f"first actions that grasp something, cloth {args.resolution}x{args.resolution})")
    print("| --- | --- | --- | --- | --- |")
    for task in args.tasks:
        cfg = measuring_config(task, args.resolution, args.override, horizon=1, camera={"render": False})
        with make_env(cfg, 1, seed=args.seed) as env:
            r = outcome_spread(env, args.transitions, args.shift, args.seed)
        print(f"| {task} | {1e3 * args.shift:.1f} mm | {1e3 * r['spread']:.1f} ({1e3 * r['spread_median']:.1f}) mm | "
              f"{1e3 * r['motion']:.1f} mm | {r['spread'] / r['motion']:.0%} |", flush=True)


if __name__ == "__main__":
    main()
