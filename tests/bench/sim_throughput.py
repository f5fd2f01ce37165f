"""Simulation throughput: pick-and-place actions per second, and rendered images per second.

    python tests/bench/sim_throughput.py [--quick] [--ablation]

Every case runs whole episodes through `workers.sim.make_env` with the task's default config, as
the data-generation stages do (the 32x32 image observation rendered after every reset and
action): ClothFold and DryCloth at 16x16, 24x24 and 32x32 with the scripted teacher (2 pickers,
1 action an episode) and the random-action policy (1 picker, 3 actions an episode), ThreeBoxes
with its teacher (3 pickers) and random actions. A case's actions/s is its actions over its wall
time (resets and policies included); p-hat is the mean normalized performance of its episodes,
printed next to the speed so that speed and quality are read together. Each case first runs one
untimed episode (another variant): a fresh environment's first episode costs up to twice a later
one (its first physics steps and render), which a data-generation worker pays once per shard.
Steps/action counts physics steps (carry + settle), ms/step is wall time over physics steps.

The full run also measures the defaults the tasks had before issue 3's tuning ("before":
0.3 m/s pickers, no cloth drag, settle until every particle is slower than 0.02 m/s checked
every 10 steps, ClothFold random places over the whole action space) side by side at 16x16.
`--ablation` adds the cumulative changes one at a time (16x16, teachers and random actions).

The machine is shared: the load average is printed with the results; compare rows of one run.

The last line is exactly `cloth16_actions_per_s: X /s`: 1 / the mean CPU seconds per action over
the four 16x16 cloth cases (ClothFold and DryCloth, teacher and random, equally weighted): actions
per second on one core, which other processes on a shared machine do not lower (the wall-clock
figure is printed above it). A line before it says how many physics steps a 16x16 DryCloth
action could take, at this run's CPU time per step and with ClothFold's cases as measured, for
that figure to reach issue 3's goal of 10, next to the steps it takes: DryCloth's carry over the
rail is what the goal turns on.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from workers.sim import default_task_config, make_env  # noqa: E402
from workers.sim.policies import TEACHER_PICKERS, random_action, run_episode, teacher_policy  # noqa: E402

#: The defaults before issue 3's speed work (the same physics otherwise).
BEFORE_PICKERS = {"speed": 0.3, "lift_height": 0.1, "settle_quantile": 1.0, "settle_speed": 0.02, "settle_check_every": 10}
BEFORE = {
    "cloth_fold": {
        "cloth": {"drag": 0.0},
        "pickers": BEFORE_PICKERS,
        "random_place_bounds": {"low": (-0.5, -0.5, 0.0), "high": (0.5, 0.5, 0.4)},
    },
    "dry_cloth": {"cloth": {"drag": 0.0}, "pickers": BEFORE_PICKERS},
}

DRAG = {"cloth_fold": 16.0, "dry_cloth": 8.0}

#: DryCloth's lift and carry over the rail faster than its descent: a third fewer physics steps,
#: the datasets as good, but a policy trained in that world worse (workers/sim/README.md), so off.
DRY_FAST_CARRY = {"lift_speed": 2.4, "carry_speed": 1.2}

#: Cumulative changes of issue 3 (each row adds one to the one above, up to the defaults; an
#: "(off)" row adds to the defaults an option they leave off).
ABLATION = [
    ("before", BEFORE),
    (
        "+ settle: 90% of particles < 0.05 m/s, every 5 steps",
        {
            t: {**BEFORE[t], "pickers": {**BEFORE_PICKERS, "settle_quantile": 0.9, "settle_speed": 0.05, "settle_check_every": 5}}
            for t in BEFORE
        },
    ),
    (
        "+ cloth drag 16/s (fold) / 8/s (dry)",
        {
            t: {**BEFORE[t], "cloth": {"drag": DRAG[t]}, "pickers": {**BEFORE_PICKERS, "settle_quantile": 0.9, "settle_speed": 0.05, "settle_check_every": 5}}
            for t in BEFORE
        },
    ),
    (
        "+ picker speed 2.0 (fold) / 0.6 m/s (dry)",
        {
            "cloth_fold": {**BEFORE["cloth_fold"], "cloth": {"drag": 16.0}, "pickers": {"speed": 2.0, "lift_height": 0.1}},
            "dry_cloth": {},
        },
    ),
    (
        "+ ClothFold lift 7.5 cm",
        {"cloth_fold": {"random_place_bounds": BEFORE["cloth_fold"]["random_place_bounds"]}, "dry_cloth": {}},
    ),
    ("+ ClothFold random places near the cloth (= defaults)", {"cloth_fold": {}, "dry_cloth": {}}),
    ("(off) DryCloth lift 2.4, carry 1.2 m/s", {"cloth_fold": {}, "dry_cloth": {"pickers": DRY_FAST_CARRY}}),
]


def run_case(
    task: str, policy: str, episodes: int, resolution: int | None, overrides: dict | None = None, horizon: int = 3
) -> dict:
    """Run ``episodes`` whole episodes of one case (random actions: ``horizon`` actions each); its
    rates, physics steps and p-hat."""
    extra = dict(overrides or {})
    if resolution is not None:
        extra["cloth"] = {**extra.get("cloth", {}), "resolution": resolution}
    teacher = policy == "teacher"
    cfg = default_task_config(task, horizon=1 if teacher else horizon, **extra)
    env = make_env(cfg, TEACHER_PICKERS[task] if teacher else 1, seed=0)
    act = teacher_policy(task) if teacher else random_action
    run_episode(env, act, env.sampler(episodes), rng=np.random.default_rng(1))  # untimed: a fresh env's first costs more
    rng = np.random.default_rng(0)
    scores, actions, steps = [], 0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(episodes):
        ts = env.reset(env.sampler(i))
        while not ts.last():
            ts = env.step(act(env, rng))
            actions += 1
            steps += env.last_pick_place.physics_steps
        scores.append(env.normalized_performance())
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return {
        "task": task,
        "policy": policy,
        "res": resolution,
        "actions": actions,
        "wall": wall,
        "aps": actions / wall,
        "cpu": cpu,
        "aps_cpu": actions / cpu,
        "phat": float(np.mean(scores)),
        "phat_min": float(np.min(scores)),
        "steps": steps / actions,
        "ms_step": 1000.0 * wall / max(steps, 1),
        "episodes": episodes,
    }


def render_rate(size: int, frames: int) -> float:
    cfg = default_task_config("cloth_fold", camera={"width": size, "height": size})
    env = make_env(cfg, 2)
    env.reset(env.sampler(0))
    renderer = env._renderer
    renderer.render(env.physics)  # warm up
    t0 = time.perf_counter()
    for _ in range(frames):
        renderer.render(env.physics)
    rate = frames / (time.perf_counter() - t0)
    env.close()
    return rate


def print_rows(title: str, rows: list[dict]) -> None:
    print(title)
    header = (
        f"{'task':<12} {'policy':<8} {'cloth':>6} {'episodes':>8} {'actions':>7} {'steps/act':>9} {'ms/step':>8} "
        f"{'actions/s':>10} {'/cpu-s':>7} {'p-hat':>7} {'min':>7}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        res = f"{r['res']}x{r['res']}" if r["res"] else "-"
        print(
            f"{r['task']:<12} {r['policy']:<8} {res:>6} {r['episodes']:>8} {r['actions']:>7} {r['steps']:>9.1f} "
            f"{r['ms_step']:>8.2f} {r['aps']:>10.2f} {r['aps_cpu']:>7.2f} {r['phat']:>+7.3f} {r['phat_min']:>+7.3f}"
        )
    print()


#: Issue 3's goal for `cloth16_actions_per_s`.
GOAL_ACTIONS_PER_S = 10.0


def cloth16_cases(rows: list[dict]) -> list[dict]:
    """The 16x16 cloth cases the headline averages over."""
    return [r for r in rows if r["res"] == 16 and r["task"] != "three_boxes"]


def cloth16_rate(rows: list[dict], clock: str = "cpu") -> float:
    return 1.0 / float(np.mean([r[clock] / r["actions"] for r in cloth16_cases(rows)]))


def dry_steps_for_goal(rows: list[dict], goal: float = GOAL_ACTIONS_PER_S) -> tuple[float, float]:
    """Physics steps a 16x16 DryCloth action could take for the four cases' rate to reach ``goal``,
    ClothFold's cases and DryCloth's CPU seconds per step as this run measured them; and the steps
    it takes (both DryCloth cases' mean)."""
    cloth16 = cloth16_cases(rows)
    fold = sum(r["cpu"] / r["actions"] for r in cloth16 if r["task"] == "cloth_fold")
    dry = [r for r in cloth16 if r["task"] == "dry_cloth"]
    seconds_per_step = float(np.mean([r["cpu"] / (r["actions"] * r["steps"]) for r in dry]))
    left = len(cloth16) / goal - fold  # CPU seconds per action the DryCloth cases may take between them
    return left / len(dry) / seconds_per_step, float(np.mean([r["steps"] for r in dry]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes, no 'before' rows: well under a minute")
    ap.add_argument("--ablation", action="store_true", help="also measure issue 3's changes one at a time (16x16)")
    args = ap.parse_args(argv)

    # per resolution: teacher episodes, random episodes, random actions per episode
    if args.quick:
        plan = {16: (3, 2, 3), 24: (1, 1, 1), 32: (1, 1, 1)}
        boxes, frames = (3, 2), 200
    else:
        plan = {16: (8, 4, 3), 24: (3, 2, 3), 32: (2, 1, 3)}
        boxes, frames = (10, 5), 1000

    t_start = time.perf_counter()
    rows = []
    for res, (n_teacher, n_random, horizon) in plan.items():
        for task in ("cloth_fold", "dry_cloth"):
            rows.append(run_case(task, "teacher", n_teacher, res))
            rows.append(run_case(task, "random", n_random, res, horizon=horizon))
    rows.append(run_case("three_boxes", "teacher", boxes[0], None))
    rows.append(run_case("three_boxes", "random", boxes[1], None))
    images = {size: render_rate(size, frames) for size in ((32,) if args.quick else (32, 64, 128))}

    before = []
    if not args.quick:
        for task in ("cloth_fold", "dry_cloth"):
            before.append(run_case(task, "teacher", 4, 16, BEFORE[task]))
            before.append(run_case(task, "random", 2, 16, BEFORE[task]))

    ablation = []
    if args.ablation:
        for label, overrides in ABLATION:
            cases = [
                run_case(task, policy, 6 if policy == "teacher" else 3, 16, overrides[task])
                for task in ("cloth_fold", "dry_cloth")
                for policy in ("teacher", "random")
            ]
            ablation.append((label, cases))

    load = os.getloadavg()
    print(f"Pick-and-place throughput, one process, 32x32 image observation on; load average {load[0]:.2f} ({os.cpu_count()} CPUs)")
    print("actions/s is wall clock; /cpu-s is per second of this process's CPU time (one core, what other load does not take)")
    print()
    print_rows("Defaults:", rows)
    if before:
        print_rows("Before issue 3's tuning (16x16, same run):", before)
    print("Rendered images (fixed camera, offscreen on CPU):")
    for size, rate in images.items():
        print(f"  {size}x{size}: {rate:8.0f} images/s")
    print()
    if ablation:
        print("Issue 3's changes, cumulative (16x16; each cell: actions per CPU-second, mean p-hat, physics steps per action):")
        head = f"{'change':<52} {'fold teacher':>23} {'fold random':>23} {'dry teacher':>23} {'dry random':>23} {'cloth16/s':>9}"
        print(head)
        print("-" * len(head))
        for label, cases in ablation:
            cells = " ".join(f"{c['aps_cpu']:5.2f}/s {c['phat']:+.3f} {c['steps']:4.0f}st".rjust(23) for c in cases)
            print(f"{label:<52} {cells} {cloth16_rate(cases):>9.2f}")
        print()
    fold = next(r for r in rows if r["res"] == 16 and r["task"] == "cloth_fold" and r["policy"] == "teacher")
    print(
        f"ClothFold 16x16 teacher: {fold['aps_cpu']:.2f} actions per CPU-second ({fold['aps']:.2f}/s wall) at normalized performance {fold['phat']:.3f} "
        f"(min {fold['phat_min']:.3f}, {fold['episodes']} variants)"
    )
    allowed, taken = dry_steps_for_goal(rows)
    print(f"{GOAL_ACTIONS_PER_S:.0f} cloth actions per CPU-second at 16x16 would leave a DryCloth action {allowed:.0f} physics "
          f"steps at this run's CPU time per step (ClothFold's cases as measured); it takes {taken:.0f}")
    print(f"cloth 16x16, wall clock: {cloth16_rate(rows, 'wall'):.2f} actions/s")
    print(f"total wall {time.perf_counter() - t_start:.1f} s")
    print(f"cloth16_actions_per_s: {cloth16_rate(rows):.2f} /s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
