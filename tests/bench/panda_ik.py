"""Panda kinematics for the deploy stage: placo IK solves per second, and planning time per action.

    python tests/bench/panda_ik.py [--quick]

Side by side in one process: a standalone pose solve (iterate to 0.1 mm from home: what
reachability checks and yaw choice cost), one velocity-limited control-tick step (what a
trajectory is made of), whole pick-and-place plans over ThreeBoxes' action bounds (waypoints,
yaw choice, reachability pre-check, tracking at the control rate, limit checks) against the
motion time they plan, and the same plans executed in lockstep on the simulated driver over a
loopback zenoh bus. Last line: `panda_plan_ms_per_action: X ms` (median).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import time

import numpy as np

from orchestrator.bus.session import free_tcp_endpoint, open_session
from workers.panda.config import ExecutorConfig, SimDriverConfig
from workers.panda.errors import UnreachableError
from workers.panda.executor import PandaExecutor
from workers.panda.frames import top_down, transform
from workers.panda.planner import ActionPlanner
from workers.panda.sim_driver import SimPandaDriver
from workers.panda.waypoints import PickPlaceAction

#: ThreeBoxes' action bounds (workers.sim.config), where the deploy stage's actions land.
LOW, HIGH = np.array([0.3, -0.15, 0.0]), np.array([0.75, 0.15, 0.2])


def bench_solves(planner: ActionPlanner, n: int, rng) -> dict[str, float]:
    kin = planner.kin
    home = planner.home
    targets = []
    for _ in range(n):
        x, y, z = rng.uniform([0.3, -0.15, 0.01], [0.75, 0.15, 0.3])
        targets.append(transform(top_down(math.atan2(y, x)), (x, y, z)))
    its, ok = [], 0
    t0 = time.perf_counter()
    for T in targets:
        res = kin.solve(T, home)
        its.append(res.iterations)
        ok += res.converged
    solve_s = time.perf_counter() - t0
    # One control tick of tracking: small moves along a line, as in a trajectory.
    kin.set_q(home)
    T0 = kin.fk()
    dt = planner.cfg.motion.dt
    steps = n * 10
    t0 = time.perf_counter()
    for k in range(steps):
        T = T0.copy()
        T[0, 3] += 0.1 * math.sin(k * 0.01)
        kin.step(T, dt)
    step_s = time.perf_counter() - t0
    return {
        "solves_per_s": n / solve_s,
        "solve_ms": 1e3 * solve_s / n,
        "iterations": float(np.mean(its)),
        "converged": ok / n,
        "qp_iterations_per_s": float(np.sum(its)) / solve_s,
        "tick_steps_per_s": steps / step_s,
        "tick_ms": 1e3 * step_s / steps,
    }


def random_actions(n: int, rng) -> list[PickPlaceAction]:
    return [PickPlaceAction(pick=tuple(rng.uniform(LOW, HIGH)), place=tuple(rng.uniform(LOW, HIGH))) for _ in range(n)]


def bench_plans(planner: ActionPlanner, actions: list[PickPlaceAction]) -> dict[str, float]:
    q = planner.home
    times, motion, ticks, unreachable = [], [], [], 0
    for i, a in enumerate(actions):
        t0 = time.perf_counter()
        try:
            plan = planner.plan(a, q, i)
        except UnreachableError:
            unreachable += 1
            continue
        times.append(time.perf_counter() - t0)
        motion.append(plan.duration_s)
        ticks.append(len(plan.joint_samples()))
        q = plan.q_end
    times_ms = 1e3 * np.array(times)
    return {
        "plan_ms_median": float(np.median(times_ms)),
        "plan_ms_p90": float(np.percentile(times_ms, 90)),
        "motion_s_median": float(np.median(motion)),
        "ticks_median": float(np.median(ticks)),
        "plan_ms_per_tick": float(np.sum(times_ms) / np.sum(ticks)),
        "unreachable": unreachable,
        "n": len(actions),
    }


def bench_execution(planner: ActionPlanner, actions: list[PickPlaceAction]) -> dict[str, float]:
    endpoint = free_tcp_endpoint()
    with contextlib.ExitStack() as stack:
        stack.enter_context(open_session("router", listen=[endpoint]))
        s_drv = stack.enter_context(open_session("client", connect=[endpoint], wait_s=5.0))
        s_exec = stack.enter_context(open_session("client", connect=[endpoint], wait_s=5.0))
        driver = stack.enter_context(SimPandaDriver(SimDriverConfig()))
        driver.serve(s_drv)
        ex = stack.enter_context(PandaExecutor(s_exec, ExecutorConfig(), planner))
        ex.wait_for_driver()
        ticks, wall, sim, track = 0, 0.0, 0.0, 0.0
        for i, a in enumerate(actions):
            plan = ex.plan(a, i)
            rep = ex.run(plan)
            ticks += len(rep.commanded)
            wall += rep.wall_s
            sim += rep.sim_times[-1] - rep.sim_times[0] if len(rep.sim_times) else 0.0
            track = max(track, float(rep.tracking_error.max()))
    return {"ticks_per_s": ticks / wall, "realtime_factor": sim / wall, "tracking_error_max": track}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    n_solves, n_plans, n_exec = (100, 8, 1) if args.quick else (1000, 50, 4)
    rng = np.random.default_rng(0)

    t0 = time.perf_counter()
    planner = ActionPlanner()
    print(f"placo Panda loaded in {time.perf_counter() - t0:.2f} s "
          f"(control rate {planner.cfg.motion.control_rate_hz:g} Hz, {planner.cfg.ik.iterations_per_tick} solver steps per tick)")

    s = bench_solves(planner, n_solves, rng)
    print(f"pose solve (to 0.1 mm from home): {s['solves_per_s']:.0f} solves/s, {s['solve_ms']:.3f} ms, "
          f"{s['iterations']:.1f} QP iterations, {100 * s['converged']:.0f}% within 1 mm / 1°; "
          f"{s['qp_iterations_per_s']:.0f} QP iterations/s")
    print(f"control tick (velocity-limited step): {s['tick_steps_per_s']:.0f} ticks/s, {s['tick_ms']:.3f} ms")

    p = bench_plans(planner, random_actions(n_plans, rng))
    print(f"pick-and-place plan: median {p['plan_ms_median']:.1f} ms, p90 {p['plan_ms_p90']:.1f} ms for "
          f"{p['motion_s_median']:.1f} s of motion ({p['ticks_median']:.0f} ticks; {p['plan_ms_per_tick']:.3f} ms per tick); "
          f"{p['unreachable']} of {p['n']} actions unreachable")

    e = bench_execution(planner, random_actions(n_exec, rng))
    print(f"lockstep execution on the simulated driver over zenoh: {e['ticks_per_s']:.0f} ticks/s, "
          f"{e['realtime_factor']:.1f}x real time, tracking error max {e['tracking_error_max']:.4f} rad")

    print(f"panda_plan_ms_per_action: {p['plan_ms_median']:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
