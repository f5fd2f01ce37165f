"""Seconds to convert one teacher demo at the paper's budgets: the population batched through
the learned dynamics vs scored one candidate at a time (the reference's loop), side by side.

    python tests/bench/convert_speed.py [--quick] [--repeats N] [--model-dir DIR] [--resolution 16]

For each cloth task, one teacher demo (the scripted 2-picker teacher) is converted for a
1-picker student by CEM in MPC mode (student horizon 3, planning horizon 2: three plans per
demo) at the paper's budget (DryCloth: 32,000 interactions, 1 iteration; ClothFold: 15,000, 2).
The batched figure is the whole conversion: scoring the population through the learned dynamics
in batches, and executing each chosen step in the true simulator. The loop is the reference's:
each candidate rolled out by itself from the start state (encoded anew each time) and scored.
``--loop-candidates`` of the demo's own candidates (drawn at random from those the search
scored) are timed at each planned horizon and the time per candidate scaled to the demo's
candidates of that horizon (scoring all of them one by one would take minutes); the loop's
demo adds the same executing time as the batched one. Two speed-ups: of
the whole demo, and of the scoring alone. This machine's speed swings by half within an hour,
so both sides count their fastest of ``--repeats``: the demo is converted that many times, and
after each conversion a block of the loop's candidates is timed, so each side's fastest comes
from the same stretch of the run.
Each task is converted with untrained models (the weights do not change the cost): the paper's
architecture as the reference builds it (the 1D-CNN + LSTM with its dense Linear -> LayerNorm ->
tanh head over all 3N outputs, the grasp rule learnt), the dynamics stage's defaults (the same
1D-CNN + LSTM with the per-particle carry head, told the grasp rule), and the one the task's
experiment file trains (``configs/<task>.yaml``'s ``stages.dynamics``: DryCloth's has no CNN),
when it differs from the defaults, and where that model is told the grasp rule, the same with
``still_without_grasp`` ("+ still": steps that hold nothing skip the head); or with a trained one
from ``--model-dir`` (a dynamics stage's output, for the DryCloth rows). The per-demo speed-up
cannot pass (loop + executing) / executing however fast the scoring (the "cap" column), and the
heads differ in what a candidate costs: the dense head one 32 x 3N product, the carry head a
small MLP per particle. The last column is the scoring time a demo 20 times faster than the loop
would leave (issue 5's goal), next to the scoring's measured time.

Then the last DryCloth row's model scores the demo again with the per-particle head's
matmuls on oneDNN (the default on the CPU) and on torch's default kernel, alternated: what the
kernel buys; and once more with each of those oneDNN matmuls timed: what they alone cost, to set
against the scoring seconds a demo 20 times faster than the loop would leave.

The last line is exactly `convert_s_per_demo: X s` (DryCloth, batched, the experiment file's model).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

import workers.stages.builtin  # noqa: E402,F401  (registers the stage kinds the experiment files name)
from orchestrator.config.resolve import load  # noqa: E402
from tests.bench.dynamics_speedup import default_predictor  # noqa: E402
from workers.models import dynamics  # noqa: E402
from workers.models.predictor import DynamicsPredictor, pick_device  # noqa: E402
from workers.planning.convert import PlannerConfig, convert_demo  # noqa: E402
from workers.planning.costs import step_weights  # noqa: E402
from workers.planning.models import LearnedModel, Objective, PlanStart  # noqa: E402
from workers.sim import default_task_config, make_env  # noqa: E402
from workers.sim.policies import teacher_policy  # noqa: E402
from workers.stages.dynamics import DynamicsConfig  # noqa: E402

REPO = Path(__file__).resolve().parents[2]

#: Issue 5's goal for the per-demo speed-up; each row prints the scoring seconds it leaves.
GOAL_SPEEDUP = 20.0


def models(task: str) -> dict[str, dict]:
    """The `DynamicsConfig` keys of each model to time: the reference's architecture, the stage's
    defaults, and the task's experiment file's, when its model differs from the defaults."""
    configured = load(REPO / "configs" / f"{task}.yaml").stages["dynamics"]
    model_fields = set(DynamicsConfig.model_fields) - {"env"} - DynamicsConfig.execution_only
    keys = {k: v for k, v in configured.model_dump(include=model_fields).items()
            if v != DynamicsConfig.model_fields[k].get_default(call_default_factory=True)}
    out = {"paper's (dense head)": {"head": "dense", "grasp_input": False}, "stage defaults": {}}
    if keys:
        out[f"configs/{task}.yaml"] = keys
    if configured.grasp_input and not configured.still_without_grasp:
        out[f"configs/{task}.yaml + still"] = {**keys, "still_without_grasp": True}
    return out


def teacher_demo(task_cfg, seed: int):
    with make_env(task_cfg.model_copy(update={"horizon": 1}), 2, seed=seed) as env:
        variant = env.sampler(0)
        start = env.reset(variant).observation["particles"]
        end = env.step(teacher_policy(task_cfg.task)(env, np.random.default_rng(seed))).observation["particles"]
    return np.stack([start, end]), variant


class TimedModel:
    """A forward model that adds up the seconds spent scoring candidates, and keeps the candidates
    of each planned horizon (an mpc demo's last plan is shorter) for the loop to score again."""

    def __init__(self, model: LearnedModel):
        self.model, self.num_pickers, self.seconds = model, model.num_pickers, 0.0
        self.scored: dict[int, list[np.ndarray]] = {}

    @property
    def candidates(self) -> Counter[int]:
        return Counter({h: sum(len(a) for a in blocks) for h, blocks in self.scored.items()})

    def costs(self, start: PlanStart, actions: np.ndarray, objective: Objective) -> np.ndarray:
        t0 = time.perf_counter()
        out = self.model.costs(start, actions, objective)
        self.seconds += time.perf_counter() - t0
        self.scored.setdefault(actions.shape[1], []).append(np.asarray(actions))
        return out

    def predict(self, start: PlanStart, actions: np.ndarray) -> np.ndarray:
        return self.model.predict(start, actions)

    def sample(self, horizon: int, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` of the candidates of this horizon, drawn at random: the loop times what the
        search actually asked (a model with ``still_without_grasp`` skips its head where nothing is held,
        and the search's own candidates hold something more often than uniform ones)."""
        pool = np.concatenate(self.scored[horizon])
        return pool[rng.choice(len(pool), size=min(count, len(pool)), replace=False)]


def convert_timed(predictor: DynamicsPredictor, env, states: np.ndarray, variant, planner: PlannerConfig, seed: int):
    """One batched conversion of the demo: its result and the timed model that scored it."""
    model = TimedModel(LearnedModel(predictor))
    return convert_demo(states, variant, env, model, planner, np.random.default_rng(seed)), model


def loop_seconds_per_candidate(predictor: DynamicsPredictor, states: np.ndarray, candidates: np.ndarray) -> float:
    """The reference's loop: one candidate sequence (H, 6k) per model call, from the start state;
    seconds per candidate over ``candidates`` (N, H, 6k) (after one warm-up call)."""
    model = predictor.model
    start = torch.as_tensor(states[0], dtype=torch.float32, device=predictor.device)
    horizon = candidates.shape[1]
    actions = torch.as_tensor(candidates, dtype=torch.float32, device=predictor.device)
    objective = Objective(np.repeat(states[-1:], horizon, axis=0), step_weights("all", horizon), "l2")
    with torch.inference_mode():
        def score(sequence: torch.Tensor) -> torch.Tensor:
            return objective.cost(start, model.rollout(start[None], sequence[None]), sequence[None])
        score(actions[0])  # warm-up
        t0 = time.perf_counter()
        for sequence in actions:
            score(sequence)
        return (time.perf_counter() - t0) / len(actions)


def time_conversion(predictor: DynamicsPredictor, task_cfg, states: np.ndarray, variant, planner: PlannerConfig,
                    loop_n: int, repeats: int, seed: int):
    """The fastest of ``repeats`` batched conversions of the demo, its timed model, and the loop's
    scoring seconds for the same candidates (a block of the loop timed after each conversion)."""
    runs, per_candidate = [], {}
    with make_env(task_cfg, 1, seed=seed) as env:
        for repeat in range(repeats):  # each conversion, then a block of the loop: the same minutes
            runs.append(convert_timed(predictor, env, states, variant, planner, seed))
            model = runs[-1][1]
            rng = np.random.default_rng(seed + repeat)
            for h in model.scored:
                block = loop_seconds_per_candidate(predictor, states, model.sample(h, loop_n // repeats, rng))
                per_candidate[h] = min(per_candidate.get(h, float("inf")), block)
    conversion, model = min(runs, key=lambda run: run[0].seconds)
    return conversion, model, sum(n * per_candidate[h] for h, n in model.candidates.items())


def matmul_kernels(predictor: DynamicsPredictor, task_cfg, states: np.ndarray, variant, planner: PlannerConfig,
                   repeats: int, seed: int) -> dict[str, float]:
    """Scoring seconds of the demo's conversion with the per-particle head's matmuls on oneDNN
    (`workers.models.dynamics.ONEDNN_MIN_ROWS`, the default) and on torch's default kernel, the
    two alternated so both see the same minutes; the fastest of ``repeats`` each."""
    settings = {"oneDNN": dynamics.ONEDNN_MIN_ROWS, "torch default": sys.maxsize}
    best = dict.fromkeys(settings, float("inf"))
    try:
        with make_env(task_cfg, 1, seed=seed) as env:
            for _ in range(repeats):
                for name, rows in settings.items():
                    dynamics.ONEDNN_MIN_ROWS = rows
                    best[name] = min(best[name], convert_timed(predictor, env, states, variant, planner, seed)[1].seconds)
    finally:
        dynamics.ONEDNN_MIN_ROWS = settings["oneDNN"]
    return best


def head_matmul_seconds(predictor: DynamicsPredictor, task_cfg, states: np.ndarray, variant, planner: PlannerConfig,
                        seed: int) -> tuple[float, float, float]:
    """One conversion of the demo with every oneDNN matmul of the per-particle head timed: its
    scoring seconds, the matmuls' seconds per scoring thread (summed over the threads the batches
    run on, divided by their number), and the GFLOPS each thread's matmuls ran at."""
    kernel, lock = dynamics._onednn_linear, threading.Lock()
    total = {"seconds": 0.0, "macs": 0}

    def timed(x, weight, *rest):
        t0 = time.perf_counter()
        y = kernel(x, weight, *rest)
        with lock:
            total["seconds"] += time.perf_counter() - t0
            total["macs"] += x.shape[0] * weight.numel()
        return y

    dynamics._onednn_linear = timed
    try:
        with make_env(task_cfg, 1, seed=seed) as env:
            _, model = convert_timed(predictor, env, states, variant, planner, seed)
    finally:
        dynamics._onednn_linear = kernel
    threads = predictor.threads or torch.get_num_threads()
    return model.seconds, total["seconds"] / threads, 2 * total["macs"] / total["seconds"] / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer loop candidates, one repeat")
    ap.add_argument("--resolution", type=int, default=16)
    ap.add_argument("--model-dir", type=Path, help="a trained DryCloth dynamics stage's output (default: untrained)")
    ap.add_argument("--loop-candidates", type=int, help="candidates timed one at a time (default 1000, quick 200)")
    ap.add_argument("--repeats", type=int,
                    help="conversions of the demo (the fastest counts), and blocks of the loop's candidates (likewise); "
                         "default 3, quick 1")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    loop_n = args.loop_candidates or (200 if args.quick else 1000)
    if args.repeats is not None and args.repeats < 1:
        ap.error(f"--repeats must be at least 1, got {args.repeats}")
    repeats = args.repeats or (1 if args.quick else 3)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"cloth {args.resolution}x{args.resolution}, 1-picker student, CEM MPC (3 plans of horizon <= 2), "
          f"torch threads {torch.get_num_threads()}")
    print(f"{'task':>10} {'model':>32} {'budget':>13} {'evaluations':>12} {'batched s/demo':>15} "
          f"{'of it scoring':>14} {'loop s/demo':>12} {'speed-up':>9} {'scoring speed-up':>17} {'cap':>6} "
          f"{f'scoring for {GOAL_SPEEDUP:.0f}x':>16}")
    headline = None
    for task in ("dry_cloth", "cloth_fold"):
        task_cfg = default_task_config(task, cloth={"resolution": args.resolution}, camera={"render": False})
        states, variant = teacher_demo(task_cfg, args.seed)
        if args.model_dir and task == "dry_cloth":
            predictors = {args.model_dir.name: DynamicsPredictor.load(args.model_dir, device=args.device)}
        else:
            predictors = {name: default_predictor(task_cfg, states[0].astype(np.float32), pick_device(args.device),
                                                  **keys) for name, keys in models(task).items()}
        planner = PlannerConfig(verify_candidates=0)  # the optimizer's time: verifying adds simulator steps
        budget, iterations = planner.budget_for(task)
        for name, predictor in predictors.items():
            conversion, model, loop_scoring = time_conversion(predictor, task_cfg, states, variant, planner, loop_n,
                                                              repeats, args.seed)
            executing = conversion.seconds - model.seconds  # the same on both sides
            loop = loop_scoring + executing
            print(f"{task:>10} {name:>32} {f'{budget}/{iterations} it':>13} {conversion.evaluations:>12} "
                  f"{conversion.seconds:>15.2f} {model.seconds:>14.2f} {loop:>12.1f} {loop / conversion.seconds:>8.1f}x "
                  f"{loop_scoring / model.seconds:>16.1f}x {loop / executing:>5.0f}x "
                  f"{loop / GOAL_SPEEDUP - executing:>15.2f}s")
            if task == "dry_cloth" and not name.endswith("+ still"):
                # the last such DryCloth row: its experiment file's model
                headline = conversion.seconds, name, (predictor, task_cfg, states, variant, planner)
    print(f"(batched: the fastest of {repeats} conversions; loop: {loop_n} of the search's candidates per planned "
          f"horizon timed one per call in {repeats} blocks, one after each conversion, the fastest block's time per candidate "
          f"scaled to the demo's candidates, plus the same executing; cap: loop / executing, the per-demo speed-up "
          f"with scoring that took no time; scoring for {GOAL_SPEEDUP:.0f}x: the scoring seconds a demo "
          f"{GOAL_SPEEDUP:.0f} times faster than the loop leaves, the executing being what it is)")
    seconds, headline_model, conversion_inputs = headline
    kernels = matmul_kernels(*conversion_inputs, repeats, args.seed)
    print(f"DryCloth, {headline_model}, scoring s/demo with the per-particle head's matmuls on "
          + ", ".join(f"{name} {t:.2f}" for name, t in kernels.items())
          + f" ({kernels['torch default'] / kernels['oneDNN']:.2f}x; conversions alternated, the fastest of {repeats} each)")
    if dynamics._onednn_linear is not None:
        scoring, matmuls, gflops = head_matmul_seconds(*conversion_inputs, args.seed)
        print(f"DryCloth, {headline_model}: of {scoring:.2f} s of scoring, the per-particle head's oneDNN matmuls alone "
              f"took {matmuls:.2f} s a thread (at {gflops:.0f} GFLOPS a thread); compare the scoring seconds "
              f"{GOAL_SPEEDUP:.0f}x leaves, above")
    print(f"convert_s_per_demo: {seconds:.2f} s")


if __name__ == "__main__":
    main()
