"""The `convert` stage: teacher demos (n pickers) -> D_student (m pickers), MAIL's heart.

Each shard converts a range of teacher demos: the planner searches the student's actions with
the learned dynamics (`workers.planning.convert`), then the actions are re-run in the true
simulator from the demo's initial state. Every attempt is logged (``attempts.mcap``, with a
``kept`` flag in each step's info); those whose final normalized performance exceeds
``keep_threshold`` form D_student (``episodes.mcap``, the format every dataset has, so the
learning stage reads it like any other). The merge puts D_student's statistics next to the
teacher's, the random data's and the one-picker demos' (the paper's table "Compare the
performance of the optimized dataset").
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field

from workers.context import MergeContext, StageContext
from workers.models.predictor import DynamicsPredictor
from workers.planning.convert import Conversion, PlannerConfig, convert_demo, padded_teacher_actions
from workers.planning.models import ForwardModel, LearnedModel, SimulatorModel
from workers.plots import comparison_histogram
from workers.sim import ThreeBoxesConfig, make_env
from workers.sim.tasks.base import SnapTarget
from workers.sim.variants import TaskVariant
from workers.stages.base import Input, Shard, Stage, StageConfig
from workers.stages.datagen import EPISODES_FILE, PERF_KEY, log_observation, morphology
from workers.stages.envconfig import EnvConfig
from workers.stages.registry import register
from workers.stats import performance_summary
from workers.trajlog import Episode, TrajectoryReader, TrajectoryWriter, merge_files

ATTEMPTS_FILE = "attempts.mcap"
HISTOGRAM_FILE = "normalized_performance.png"
#: The datasets the merge compares D_student with, by input slot.
COMPARED = ("teacher", "random", "demo1p")


class ConvertConfig(StageConfig):
    execution_only = frozenset({"device", "torch_threads", "candidates_per_call"})

    env: EnvConfig = Field(default_factory=ThreeBoxesConfig, description="the task (default: the experiment's env)")
    model: Literal["learned", "simulator"] = Field("learned", description="learned: the dynamics stage's model "
                                                                          "(MAIL); simulator: the true simulator "
                                                                          "as the model (an oracle, slow)")
    pickers: int | None = Field(None, ge=1, description="the student's pickers; default: the dynamics model's")
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    keep_threshold: float = Field(0.3, description="D_student keeps episodes whose final normalized performance "
                                                   "exceeds this")
    demos: int | None = Field(None, ge=1, description="convert the first this many teacher demos (default: all)")
    demos_per_shard: int = Field(5, ge=1, description="demos per job; shards run on several workers at once")
    snap_picks: bool = Field(True, description="D_student's pick points are moved onto what they grasp (the "
                                               "pickers snap there anyway: the same outcome), so a policy learns "
                                               "where to pick, not the planner's sampling noise around it")
    snap_to: SnapTarget = Field("grasped", description="where snap_picks moves a pick: onto what it grasps, or "
                                                       "(basin) to the middle of the picks that grasp the same thing, "
                                                       "as far as it can be from grasping something else: on a cloth's "
                                                       "border outside the cloth, so a policy picking a little short "
                                                       "still grasps the border")
    park_idle_pickers: bool = Field(False, description="D_student's pickers that grasp nothing pick and place at "
                                                       "the task's idle point (the same outcome), so a policy learns "
                                                       "one idle action, not the planner's samples out of reach")
    images: bool = Field(True, description="log the camera image of every state")
    step_seconds: float = Field(1.0, gt=0, description="log time between states in the MCAP files")
    seed: int = Field(0, description="seeds the optimizers, with the experiment seed and the demo index")
    # execution
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="where the dynamics model runs")
    torch_threads: int | None = Field(None, ge=1, description="torch intra-op threads (default: torch's own)")
    candidates_per_call: int | None = Field(None, ge=1, description="candidates per batched model call (1: the "
                                                                    "reference's one-at-a-time loop; default: sized "
                                                                    "by particles so the activations stay in cache)")


@register
class Convert(Stage):
    """Indirect trajectory optimization of every teacher demo into the student's morphology."""

    kind = "convert"
    Config = ConvertConfig
    inputs = {
        "teacher": Input(default="teacher_demos", doc="the n-picker teacher demos (episodes.mcap)"),
        "dynamics": Input(default="dynamics", optional=True, doc="the learned dynamics (model.pt); needed when "
                                                                 "the teacher has more pickers than the student"),
        "random": Input(default="random_data", optional=True, doc="compared with D_student in the metrics"),
        "demo1p": Input(default="demo1p", optional=True, doc="compared with D_student in the metrics"),
    }

    def shards(self, upstream):
        available = upstream["teacher"][0].metrics.get("episodes", 0)
        total = min(self.config.demos or available, available)
        if total < 1:
            raise ValueError("the teacher stage produced no demos to convert")
        starts = list(range(0, total, self.config.demos_per_shard))
        return [Shard(i, len(starts), {"start": s, "stop": min(s + self.config.demos_per_shard, total)})
                for i, s in enumerate(starts)]

    def run(self, ctx: StageContext) -> dict[str, Any]:
        c: ConvertConfig = self.config
        if c.torch_threads is not None:
            torch.set_num_threads(c.torch_threads)
        start, stop = ctx.shard.params["start"], ctx.shard.params["stop"]
        with TrajectoryReader(ctx.input("teacher") / EPISODES_FILE) as reader:
            demos = [reader.episode(i) for i in range(start, stop)]
        learned = self._learned_model(ctx)
        pickers = c.pickers or (learned.num_pickers if learned else None)
        if pickers is None:
            raise ValueError("convert: set `pickers` (the student's) or give the stage a `dynamics` input")
        if learned is not None and learned.num_pickers != pickers:
            raise ValueError(f"convert: pickers is {pickers} but the dynamics model was trained for "
                             f"{learned.num_pickers} picker(s)")
        env_cfg = c.env if c.images else c.env.model_copy(
            update={"camera": c.env.camera.model_copy(update={"render": False})})
        records = []
        with make_env(env_cfg, pickers, seed=self.seed) as env, \
                self._oracle(env_cfg, pickers, learned) as oracle, \
                _Logs(ctx.output_dir, c, pickers, start, env.horizon) as logs:
            model: ForwardModel = learned if learned is not None else SimulatorModel(oracle)
            for n, demo in enumerate(demos):
                self._check_demo(demo)
                variant = TaskVariant.model_validate(demo.variant)
                rng = np.random.default_rng([self.seed, c.seed, demo.index])
                teacher_actions = demo.actions.astype(np.float64)
                if demo.num_pickers <= pickers:
                    conversion = padded_teacher_actions(teacher_actions, variant, env)
                else:
                    conversion = convert_demo(demo.particles, variant, env, model, c.planner, rng,
                                              teacher_actions=teacher_actions)
                record = logs.resimulate(env, demo, variant, conversion)
                records.append(record)
                kept = [r["final_normalized"] for r in records if r["kept"]]
                ctx.progress(n + 1, len(demos), "demos", p_hat=record["final_normalized"],
                             kept_fraction=len(kept) / len(records))
        return {"demos": len(records), "student_pickers": pickers, "teacher_pickers": demos[0].num_pickers,
                "records": records}

    def merge(self, ctx: MergeContext) -> dict[str, Any]:
        c: ConvertConfig = self.config
        kept = merge_files([d / EPISODES_FILE for d in ctx.shard_dirs], ctx.output_dir / EPISODES_FILE)
        merge_files([d / ATTEMPTS_FILE for d in ctx.shard_dirs], ctx.output_dir / ATTEMPTS_FILE)
        records = [r for m in ctx.shard_metrics for r in m["records"]]
        student = [r["final_normalized"] for r in records if r["kept"]]
        attempts = [r["final_normalized"] for r in records]
        compared = {slot: (ctx.input_metrics.get(slot) or [{}])[0].get(PERF_KEY) for slot in COMPARED}
        table = {"student": performance_summary(student), "attempts": performance_summary(attempts),
                 **{slot: summary for slot, summary in compared.items() if summary}}
        seconds = [r["seconds"] for r in records]
        pickers = ctx.shard_metrics[0]
        comparison_histogram({"all attempts": attempts, "D_student (kept)": student}, ctx.output_dir / HISTOGRAM_FILE,
                             title=f"convert {pickers['teacher_pickers']}->{pickers['student_pickers']} pickers on "
                                   f"{c.env.task}: kept {len(student)}/{len(records)} "
                                   f"(threshold {c.keep_threshold})")
        (ctx.output_dir / "conversions.json").write_text(json.dumps(records, indent=1))
        return {
            "episodes": kept,
            "demos": len(records),
            "kept_fraction": len(student) / len(records),
            "task": c.env.task,
            "pickers": pickers["student_pickers"],
            "teacher_pickers": pickers["teacher_pickers"],
            "optimizer": c.planner.optimizer.name,
            "mode": c.planner.mode,
            "verify_candidates": c.planner.candidates_to_verify,
            PERF_KEY: table["student"],
            "comparison": table,
            "seconds_per_demo": performance_summary(seconds),
        }

    def _learned_model(self, ctx: StageContext) -> LearnedModel | None:
        if not ctx.inputs.get("dynamics") or self.config.model == "simulator":
            return None
        predictor = DynamicsPredictor.load(ctx.input("dynamics"), self.config.device, self.config.candidates_per_call)
        return LearnedModel(predictor)

    def _oracle(self, env_cfg, pickers: int, learned: LearnedModel | None):
        """A second simulator for the `simulator` model to roll candidates out in (the first
        one executes the plan); none when the learned model plans."""
        if learned is not None:
            return contextlib.nullcontext()
        return make_env(env_cfg.model_copy(update={"camera": env_cfg.camera.model_copy(update={"render": False})}),
                        pickers, seed=self.seed)

    def _check_demo(self, demo: Episode) -> None:
        if demo.task != self.config.env.task:
            raise ValueError(f"teacher demo {demo.index} is of task {demo.task!r}, env.task is "
                             f"{self.config.env.task!r}")
        if demo.particles is None or not demo.complete:
            raise ValueError(f"teacher demo {demo.index} has no complete particle states to match")


class _Logs:
    """The shard's two trajectory files: every attempt, and the kept ones (D_student)."""

    def __init__(self, out: Path, c: ConvertConfig, pickers: int, first: int, horizon: int):
        step_ns = round(c.step_seconds * 1e9)
        common = dict(task=c.env.task, step_seconds=c.step_seconds,
                      metadata={"pickers": str(pickers), "kind": "convert", "optimizer": c.planner.optimizer.name},
                      start_time_ns=first * (horizon + 1) * step_ns)
        self.c, self.pickers = c, pickers
        self.attempts = TrajectoryWriter(out / ATTEMPTS_FILE, source="student_attempt", **common)
        self.kept = TrajectoryWriter(out / EPISODES_FILE, source="student", **common)

    def __enter__(self) -> _Logs:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        for w in (self.attempts, self.kept):
            w.__exit__(exc_type, exc, tb)

    def resimulate(self, env, demo: Episode, variant: TaskVariant, conversion: Conversion) -> dict[str, Any]:
        """Re-run the actions from the demo's initial state in the true simulator, log the
        episode to both files (to D_student only when kept), and describe it."""
        started = time.perf_counter()
        ts = env.reset(variant)
        observations, steps = [ts.observation], []
        for action in conversion.actions:
            if self.c.snap_picks:
                action = env.snap_picks(action, self.c.snap_to)
            if self.c.park_idle_pickers:
                action = env.park_idle(action)
                if self.c.planner.sort_pickers:
                    action = env.action_space.sorted_pickers(action)  # a parked pick moves to the idle corner: re-order
            ts = env.step(action)
            steps.append(dict(action=action, reward=float(ts.reward), performance=env.performance(),
                              normalized_performance=env.normalized_performance()))
            observations.append(ts.observation)
        final = env.normalized_performance()
        kept = final > self.c.keep_threshold
        info = {"teacher_demo": demo.index, "kept": kept, "optimized": conversion.optimized,
                "plan_costs": conversion.plan_costs}
        for writer in (self.attempts, self.kept) if kept else (self.attempts,):
            writer.begin_episode(demo.index, num_pickers=self.pickers, variant=variant.model_dump(mode="json"),
                                 seed=demo.seed, morphology=morphology(self.pickers))
            log_observation(writer, observations[0])
            for step, obs in zip(steps, observations[1:]):
                writer.step(**step, info=info)
                log_observation(writer, obs)
            writer.end_episode(performance=env.performance(), normalized_performance=final)
        return {"teacher_demo": demo.index, "final_normalized": final, "kept": kept,
                "teacher_final_normalized": demo.final_normalized_performance,
                "seconds": conversion.seconds, "resimulate_seconds": time.perf_counter() - started,
                "evaluations": conversion.evaluations, "plan_costs": conversion.plan_costs,
                "optimized": conversion.optimized, "candidates_tried": conversion.tried}
