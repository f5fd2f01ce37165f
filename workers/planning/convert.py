"""Indirect trajectory optimization: one teacher demonstration -> the student's action sequence.

The teacher (n pickers) shows what should happen to the object; the student (m pickers) cannot
copy its actions, but it can search for its own actions whose predicted outcome matches the
teacher's object states. Two schedules:

- ``mpc`` (the reference's): at every real step plan ``planning_horizon`` steps ahead from the
  true simulator's state, execute the first action, shift the search distribution by one step
  and plan again;
- ``open_loop``: plan the whole student horizon once from the initial state.

With n <= m nothing needs optimizing: the student does the teacher's actions with its extra
pickers idle (the paper's padding trick).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from workers.planning.costs import CostConfig, step_weights
from workers.planning.models import ForwardModel, Objective, PlanStart, replay
from workers.planning.optimizers import CEMConfig, OptimizerConfig, optimize
from workers.sim.env import PickPlaceEnv
from workers.sim.policies.base import noop_action
from workers.sim.variants import TaskVariant

#: Interactions (candidate action steps evaluated) and CEM iterations per plan, per task. The
#: cloth budgets are the paper's; ThreeBoxes' (not given there) is sized like ClothFold's.
PAPER_BUDGETS: dict[str, tuple[int, int]] = {"dry_cloth": (32_000, 1), "cloth_fold": (15_000, 2),
                                             "three_boxes": (15_000, 2)}

#: Candidate first steps an mpc plan tries in the simulator unless the config says otherwise: on
#: ThreeBoxes 8 took D_student from 0.80 to 0.90 and 16 did no better.
MPC_VERIFY_CANDIDATES = 8


class PlannerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["mpc", "open_loop"] = Field("mpc", description="mpc: replan after every executed step from the "
                                                                 "true state; open_loop: plan the whole horizon once")
    planning_horizon: int = Field(2, ge=1, description="steps planned ahead in mpc mode (the reference: 2)")
    budget: int | None = Field(None, ge=1, description="interactions per plan (population x iterations x planned "
                                                       "steps); default: the paper's for the task")
    iterations: int | None = Field(None, ge=1, description="optimizer iterations per plan; default: the paper's")
    optimizer: OptimizerConfig = Field(default_factory=CEMConfig, description="cem, cmaes, mppi or random")
    cost: CostConfig = Field(default_factory=CostConfig)
    verify_candidates: int | None = Field(None, ge=0, description="mpc: try up to this many of the plan's best first "
                                                               "steps in the true simulator and execute one (see "
                                                               "verify_tolerance); 0: execute the best unchecked, as "
                                                               "the reference does; default: 8 in mpc, none open loop "
                                                               "(it executes nothing while planning)")
    verify_tolerance: float = Field(0.0, ge=0, description="a step is as predicted when the mean particle distance "
                                                           "between outcome and prediction is at most this times the "
                                                           "larger of the two motions; 0: try every candidate and "
                                                           "execute the one whose outcome came closest to the goal")
    sort_pickers: bool = Field(True, description="every candidate the optimizer samples has its pickers ordered by pick "
                                                 "x (then y), and is scored, refit and executed so: the pickers are "
                                                 "interchangeable, and a policy learning from D_student in the "
                                                 "planner's arbitrary order averages the orders (ThreeBoxes 3->2: "
                                                 "about half the steps came each way), as CEM's elites do")
    match_intermediate: bool = Field(False, description="multiple shooting: student step h is matched to the "
                                                        "teacher's state at the same fraction of its demo, not "
                                                        "only to the final state")
    warm_start: Literal["none", "teacher"] = Field(
        "none", description="teacher: the search for student step t starts around the teacher's step t, its "
                            "pickers merged into the student's (see teacher_prior); none: around the middle of the "
                            "action space with init_std, as the reference does")
    warm_start_std: float = Field(0.1, gt=0, description="the search's standard deviation around a teacher step "
                                                         "(normalized action units; 0.1 is 5% of an axis' range)")

    @model_validator(mode="after")
    def _verify_needs_mpc(self) -> PlannerConfig:
        if self.verify_candidates and self.mode != "mpc":
            raise ValueError("verify_candidates checks executed steps, so it needs mode: mpc")
        return self

    @property
    def candidates_to_verify(self) -> int:
        if self.mode != "mpc":
            return 0
        return MPC_VERIFY_CANDIDATES if self.verify_candidates is None else self.verify_candidates

    def budget_for(self, task: str) -> tuple[int, int]:
        budget, iterations = PAPER_BUDGETS[task]
        return self.budget or budget, self.iterations or iterations

    def population(self, task: str, steps: int) -> tuple[int, int]:
        """Population and iterations of every plan: budget ÷ iterations ÷ the planned steps (the
        whole horizon open loop, ``planning_horizon`` in mpc). The last mpc plans, cut short by
        the end of the episode, keep the population and so use less than the budget."""
        budget, iterations = self.budget_for(task)
        return max(1, budget // (iterations * steps)), iterations


@dataclass
class Conversion:
    actions: np.ndarray  # (H, 6m) the student's action sequence
    seconds: float  # optimizing (and, in mpc, executing) it
    evaluations: int = 0  # candidate sequences scored
    plan_costs: list[float] = field(default_factory=list)  # best predicted cost of each plan
    optimized: bool = True  # False: the teacher's actions padded with idle pickers
    tried: list[int] = field(default_factory=list)  # per executed step, the candidates tried (verify_candidates)


def student_goals(teacher_states: np.ndarray, horizon: int, match_intermediate: bool) -> np.ndarray:
    """(T+1, N, 3) teacher states -> (horizon, N, 3): the state wanted after each student step.
    Without intermediate matching every step aims at the final state (the reference's cost sums
    the distance to it over the planned steps)."""
    t_steps = len(teacher_states) - 1
    if not match_intermediate:
        return np.repeat(teacher_states[-1:], horizon, axis=0)
    picks = [min(t_steps, math.ceil(h * t_steps / horizon)) for h in range(1, horizon + 1)]
    return teacher_states[picks]


def teacher_prior(teacher_actions: np.ndarray, student_pickers: int) -> np.ndarray:
    """(T, 6n) normalized teacher actions -> (T, 6m) student actions to search around: the n
    teacher pickers are split, in their order, into m groups as even as they come, and student
    picker j picks at the centroid of group j's picks and places at the centroid of its places.

    On cloth this is the student's version of the teacher's gesture: two corners of an edge
    folded (or hung) together become the edge's middle carried the same way. A policy learns such
    a function of the state precisely; where each demo's search starts anywhere, D_student's first
    actions land wherever one hang happened to work (DryCloth: a median 20 cm from the edge's
    middle, on any edge or corner), and a policy learns their average. Box tasks have no such
    centroid (between two boxes there is nothing to grasp)."""
    actions = np.asarray(teacher_actions, dtype=float)
    n = actions.shape[-1] // 6
    if actions.ndim != 2 or actions.shape[-1] != 6 * n or n < student_pickers:
        raise ValueError(f"teacher actions must be (T, 6n) with n >= {student_pickers} pickers, got {actions.shape}")
    picks, places = actions[:, :3 * n].reshape(-1, n, 3), actions[:, 3 * n:].reshape(-1, n, 3)
    groups = np.array_split(np.arange(n), student_pickers)
    merged = [np.stack([points[:, g].mean(axis=1) for g in groups], axis=1) for points in (picks, places)]
    return np.concatenate([m.reshape(len(actions), -1) for m in merged], axis=1)


def _fresh_rows(prior: np.ndarray | None, first: int, count: int, action_dim: int,
                cfg: PlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The search distribution of student steps ``first`` .. ``first + count`` that no earlier plan
    has looked at: around the teacher's step where there is one, else the optimizer's default."""
    mean = np.zeros((count, action_dim))
    std = np.full((count, action_dim), float(getattr(cfg.optimizer, "init_std", 1.0)))
    if prior is not None:
        rows = [h for h in range(count) if first + h < len(prior)]
        mean[rows] = prior[[first + h for h in rows]]
        std[rows] = cfg.warm_start_std
    return mean, std


def convert_demo(teacher_states: np.ndarray, variant: TaskVariant, env: PickPlaceEnv, model: ForwardModel,
                 cfg: PlannerConfig, rng: np.random.Generator, teacher_actions: np.ndarray | None = None) -> Conversion:
    """Optimize the student's (``env``'s pickers) actions for one teacher demo. ``env`` is the
    true simulator the mpc schedule executes in; ``model`` scores candidates. ``teacher_actions``
    (T, 6n) are needed with ``cfg.warm_start: teacher``."""
    started = time.perf_counter()
    horizon, action_dim, task = env.horizon, 6 * env.num_pickers, env.task.cfg.task
    goals = student_goals(np.asarray(teacher_states, dtype=np.float64), horizon, cfg.match_intermediate)
    prior = None
    if cfg.warm_start == "teacher":
        if teacher_actions is None:
            raise ValueError("planner.warm_start: teacher needs the teacher's actions")
        prior = teacher_prior(teacher_actions, env.num_pickers)
    particles = env.reset(variant).observation["particles"]
    executed: list[np.ndarray] = []
    result = Conversion(np.zeros((0, action_dim)), 0.0)
    mean = std = None
    steps = horizon if cfg.mode == "open_loop" else min(cfg.planning_horizon, horizon)
    population, iterations = cfg.population(task, steps)
    while len(executed) < horizon:
        t = len(executed)
        steps = min(steps, horizon - t)
        if mean is None:
            mean, std = _fresh_rows(prior, t, steps, action_dim, cfg)
        mean, std = mean[:steps], std[:steps]
        start = PlanStart(particles, variant, np.asarray(executed).reshape(t, action_dim))
        objective = Objective(goals[t:t + steps], step_weights(cfg.cost.steps, steps), cfg.cost.distance,
                              pick_weight=cfg.cost.pick_weight, place_height_weight=cfg.cost.place_height_weight,
                              grasp_weight=cfg.cost.grasp_weight, grasp_radius=env.task.cfg.pickers.grasp_radius,
                              bounds=(env.action_space.low, env.action_space.high))
        plan = optimize(cfg.optimizer, lambda a: model.costs(start, a, objective), steps, action_dim, population,
                        iterations, rng, mean, std, keep=max(1, cfg.candidates_to_verify),
                        canonical=env.action_space.sorted_pickers if cfg.sort_pickers else None)
        result.evaluations += plan.evaluations
        result.plan_costs.append(plan.cost)
        if cfg.mode == "open_loop":
            executed.extend(plan.actions)
            break
        if cfg.candidates_to_verify:
            action, particles, tried = _verified_step(env, model, start, plan.ranked[:, :1], goals[t],
                                                      cfg.verify_tolerance)
            result.tried.append(tried)
        else:
            action = plan.actions[0]
            particles = env.step(action).observation["particles"]
        executed.append(action)
        mean, std = _shifted(plan.mean, plan.std, _fresh_rows(prior, len(executed) + len(plan.mean) - 1, 1,
                                                              action_dim, cfg))
    result.actions = np.asarray(executed)
    result.seconds = time.perf_counter() - started
    return result


def _verified_step(env: PickPlaceEnv, model: ForwardModel, start: PlanStart, candidates: np.ndarray,
                   goal: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Execute the first of ``candidates`` (K, 1, A) whose true outcome the model predicted (with
    a tolerance), else the one whose outcome came closest to ``goal``. A planner exploits the
    model's mistakes (a grasp it believes in that misses, a drop it believes lands where it
    aims); the true simulator, which mpc executes in anyway, catches them. Returns the action,
    the state it reached, and how many were tried."""
    predicted = model.predict(start, candidates)[:, 0] if tolerance > 0 else None
    now = np.asarray(start.particles, dtype=np.float64) if predicted is not None else None
    outcomes: list[np.ndarray] = []
    for k, action in enumerate(candidates[:, 0]):
        if k:
            replay(env, start)
        reached = np.asarray(env.step(action).observation["particles"], dtype=np.float64)
        outcomes.append(reached)
        if predicted is not None:
            mismatch = np.linalg.norm(reached - predicted[k], axis=1).mean()
            motion = max(np.linalg.norm(reached - now, axis=1).mean(), np.linalg.norm(predicted[k] - now, axis=1).mean())
            if mismatch <= tolerance * motion:
                return action, reached, k + 1
    best = int(np.argmin([np.linalg.norm(o - goal, axis=1).mean() for o in outcomes]))
    if best != len(outcomes) - 1:
        replay(env, start)
        env.step(candidates[best, 0])
    return candidates[best, 0], outcomes[best], len(outcomes)


def _shifted(mean: np.ndarray, std: np.ndarray,
             fresh: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Warm start for the next plan: drop the executed step, ``fresh`` (one row each) for the new last step."""
    if len(mean) < 2:
        return None, None
    return np.concatenate([mean[1:], fresh[0]]), np.concatenate([std[1:], fresh[1]])


def padded_teacher_actions(teacher_actions: np.ndarray, variant: TaskVariant, env: PickPlaceEnv) -> Conversion:
    """n <= m: the student's first n pickers do the teacher's actions, the others pick and place
    where nothing can be grasped. The idle point depends on the state, so the actions are built
    while stepping ``env``."""
    started = time.perf_counter()
    n = teacher_actions.shape[-1] // 6
    m = env.num_pickers
    if n > m:
        raise ValueError(f"a teacher with {n} pickers cannot be padded to a student with {m}")
    env.reset(variant)
    out = []
    for action in teacher_actions:
        idle = noop_action(env)
        picks, places = idle[: 3 * m].reshape(m, 3), idle[3 * m:].reshape(m, 3)
        picks[:n], places[:n] = action[: 3 * n].reshape(n, 3), action[3 * n:].reshape(n, 3)
        out.append(np.concatenate([picks.ravel(), places.ravel()]))
        env.step(out[-1])
    return Conversion(np.asarray(out), time.perf_counter() - started, optimized=False)
