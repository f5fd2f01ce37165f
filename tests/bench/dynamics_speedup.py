"""Batched learned-dynamics prediction vs the true simulator, in pick-and-place transitions per
second, side by side in one process.

    python tests/bench/dynamics_speedup.py [--quick] [--model DIR] [--task cloth_fold] [--resolution 16]

The simulator runs random pick-and-place actions (one picker, no camera) on a cloth of
``resolution`` x ``resolution`` particles, one transition at a time as it must. The model is the
`dynamics` stage's default architecture (or a trained one from ``--model``, a dynamics stage's
output directory), rolled out by `DynamicsPredictor` over the task's horizon for a population
of action sequences from one start state, as the conversion stage's CEM calls it. The weights
do not change the cost, so an untrained default model measures the same as a trained one.
Each population's figure is the fastest of ``--repeats`` timed calls after one warm-up.

The last line is exactly `dynamics_speedup: X x`: the model's transitions/s at population 1,000
over the simulator's.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from workers.models.dynamics import DynamicsModel  # noqa: E402
from workers.models.predictor import DynamicsPredictor, best_rollout_seconds, particle_picks, pick_device  # noqa: E402
from workers.sim import default_task_config, make_env  # noqa: E402
from workers.sim.policies import random_action  # noqa: E402
from workers.stages.dynamics import DynamicsConfig  # noqa: E402

HEADLINE_POPULATION = 1000


def simulator_rate(env, actions: int, seed: int) -> tuple[float, np.ndarray]:
    """Transitions/s of the simulator's pick-and-place (env.step only), and a start state."""
    rng = np.random.default_rng(seed)
    start = env.reset(env.sampler(0)).observation["particles"].astype(np.float32)
    elapsed = 0.0
    for i in range(actions):
        if i and i % env.horizon == 0:
            env.reset(env.sampler(i))
        action = random_action(env, rng)
        t0 = time.perf_counter()
        env.step(action)
        elapsed += time.perf_counter() - t0
    return actions / elapsed, start


def default_predictor(task_cfg, start: np.ndarray, device: torch.device, **model_keys) -> DynamicsPredictor:
    """The stage's default architecture (or the one ``model_keys`` of `DynamicsConfig` set),
    normalized for this cloth (its RMS radius; a displacement scale of the cloth's size)."""
    cfg = DynamicsConfig(env=task_cfg, **model_keys)
    radius = float(np.sqrt(((start - start.mean(axis=0)) ** 2).sum(axis=-1).mean()))
    net = cfg.net_config(len(start), 1, position_scale=radius, displacement_scale=(2 * radius,) * 3)
    return DynamicsPredictor(DynamicsModel(net).to(device), chunk_size=cfg.inference_chunk)


def model_rate(predictor: DynamicsPredictor, start: np.ndarray, population: int, horizon: int, repeats: int,
               seed: int) -> float:
    """Transitions/s of a population of random action sequences picking on the start state's
    particles, as the simulator's random actions do."""
    rng = np.random.default_rng(seed)
    actions = torch.from_numpy(particle_picks(start, population, horizon, predictor.model.cfg, rng))
    actions, start_t = actions.to(predictor.device), torch.from_numpy(start).to(predictor.device)
    return population * horizon / best_rollout_seconds(predictor, start_t, actions, repeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer simulator actions and repeats")
    ap.add_argument("--task", default="cloth_fold", choices=["cloth_fold", "dry_cloth"])
    ap.add_argument("--resolution", type=int, default=16, help="cloth particles per side")
    ap.add_argument("--model", type=Path, help="a dynamics stage's output directory (default: untrained default model)")
    ap.add_argument("--populations", type=int, nargs="+", default=[1, 100, 1000, 10000])
    ap.add_argument("--sim-actions", type=int, help="simulated transitions (default 12, quick 3)")
    ap.add_argument("--repeats", type=int, help="timed predictions per population (default 5, quick 2)")
    ap.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    ap.add_argument("--threads", type=int, help="torch threads (default: torch's own)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sim_actions = args.sim_actions or (3 if args.quick else 12)
    repeats = args.repeats or (2 if args.quick else 5)
    if args.threads:
        torch.set_num_threads(args.threads)
    if HEADLINE_POPULATION not in args.populations:
        args.populations.append(HEADLINE_POPULATION)

    task_cfg = default_task_config(args.task, cloth={"resolution": args.resolution}, camera={"render": False})
    with make_env(task_cfg, 1, seed=args.seed) as env:
        sim, start = simulator_rate(env, sim_actions, args.seed)
    if args.model:
        predictor = DynamicsPredictor.load(args.model, device=args.device)
    else:
        predictor = default_predictor(task_cfg, start, pick_device(args.device))
    if predictor.num_particles != len(start):
        raise SystemExit(f"the model predicts {predictor.num_particles} particles, the cloth has {len(start)}")

    print(f"{args.task} {args.resolution}x{args.resolution} ({len(start)} particles), horizon {task_cfg.horizon}, "
          f"torch threads {torch.get_num_threads()}, device {predictor.device}, model {args.model or 'default (untrained)'} "
          f"{predictor.model.cfg.architecture}/{predictor.model.cfg.head}")
    print(f"{'':>22} {'transitions/s':>14} {'x simulator':>12}")
    print(f"{'simulator':>22} {sim:>14.2f} {1.0:>12.1f}   ({sim_actions} pick-and-place actions)")
    rates = {}
    for population in sorted(args.populations):
        rates[population] = model_rate(predictor, start, population, task_cfg.horizon, repeats, args.seed)
        print(f"{'model, population ' + str(population):>22} {rates[population]:>14.0f} {rates[population] / sim:>12.0f}")
    print(f"dynamics_speedup: {rates[HEADLINE_POPULATION] / sim:.0f} x")


if __name__ == "__main__":
    main()
