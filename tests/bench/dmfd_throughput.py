"""DMfD training throughput: environment steps per second of the whole loop (exploration in
subprocess environments, N updates every N steps, the validations at its start and end), on a
16x16 cloth and on ThreeBoxes, side by side in one process.

    python tests/bench/dmfd_throughput.py [--quick] [--steps 100] [--task cloth_fold] [--envs 2]
                                          [--batch 256] [--hidden 256] [--threads N]

No demonstrations (``demos: none``): the buffer fills from exploration, which costs the same per
update as a pre-filled one. Everything else is the stage's default config (image 32x32, the
default update schedule scaled to ``--steps``), so the figure is what a `dmfd` job sees.

The last line is exactly `dmfd_env_steps_per_s: X /s` (the 16x16 cloth).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import torch  # noqa: E402

from workers.models.dmfd import DMfDConfig, Learner  # noqa: E402
from workers.sim import default_task_config  # noqa: E402
from workers.sim.vector_env import VectorEnv  # noqa: E402


class _Quiet:
    """Progress and checkpoints go nowhere, and nothing cancels: only the loop's own cost is timed."""

    def progress(self, *args, **kwargs) -> None:
        pass

    def save_checkpoint(self, data: bytes) -> None:
        pass

    def check_cancelled(self) -> None:
        pass


def measure(task_cfg, args) -> dict:
    block = min(50, args.steps)
    cfg = DMfDConfig(env=task_cfg, demos="none", env_steps=args.steps, update_every=block, updates_per_block=block,
                     batch_size=args.batch, actor={"hidden": (args.hidden, args.hidden)},
                     critic_hidden=(args.hidden, args.hidden), validate_every=10 * args.steps,
                     validation_episodes=args.envs, checkpoint_every=10 * args.steps, num_envs=args.envs,
                     buffer_size=10 * args.steps)
    with VectorEnv(cfg.env, cfg.pickers, cfg.num_envs) as venv:
        state_dim = 3 * len(venv.spec.key_point_ids) + 3 * cfg.pickers
        learner = Learner(cfg, [], venv.spec.key_point_ids, state_dim, seed=0, device=torch.device("cpu"))
        learner.train(venv, _Quiet())
    return learner.summary([c["normalized_performance"] for c in learner.curve[-1:]])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="50 env steps per task")
    ap.add_argument("--steps", type=int, default=100, help="env steps per task")
    ap.add_argument("--task", default="cloth_fold", choices=["cloth_fold", "dry_cloth"], help="the cloth task")
    ap.add_argument("--resolution", type=int, default=16)
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--hidden", type=int, default=256, help="actor and critic MLP width (the paper: 1024)")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    args = ap.parse_args()
    if args.quick:
        args.steps = 50
    if args.threads:
        torch.set_num_threads(args.threads)
    tasks = {f"{args.task} {args.resolution}x{args.resolution}": default_task_config(args.task, cloth={"resolution": args.resolution}),
             "three_boxes": default_task_config("three_boxes")}
    print(f"{args.steps} env steps per task, {args.envs} subprocess envs, batch {args.batch}, MLP width {args.hidden}, "
          f"torch threads {torch.get_num_threads()}")
    print(f"{'task':>18} {'env steps/s':>12} {'updates':>8} {'seconds':>8}")
    rates = {}
    for name, task_cfg in tasks.items():
        m = measure(task_cfg, args)
        rates[name] = m["env_steps_per_s"]
        print(f"{name:>18} {m['env_steps_per_s']:>12.2f} {m['updates']:>8} {m['seconds']:>8.1f}")
    print(f"dmfd_env_steps_per_s: {next(iter(rates.values())):.2f} /s")


if __name__ == "__main__":
    main()
