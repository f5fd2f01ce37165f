"""The data-generation stages: scripted teacher demos (n pickers), random student-morphology
data, and scripted one-picker demos (D_demo1p, for comparison).

All three roll a policy out in the true simulator over seeded task variants and log every state
and transition to MCAP. Episodes are sharded (`episodes_per_shard`); each shard writes one file,
and the merge concatenates them into `episodes.mcap` with a histogram of the final normalized
performance. Episode i always uses variant `variant_offset + i` and its own random stream, so
the data does not depend on how it was sharded.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from workers.context import MergeContext, StageContext
from workers.plots import comparison_histogram
from workers.sim import ThreeBoxesConfig, make_env
from workers.sim.policies import TEACHER_PICKERS, one_picker_policy, random_action, teacher_policy
from workers.stages.base import Shard, Stage, StageConfig
from workers.stages.envconfig import EnvConfig
from workers.stages.registry import register
from workers.stats import performance_summary
from workers.trajlog import TrajectoryWriter, merge_files

EPISODES_FILE = "episodes.mcap"
PERF_KEY = "normalized_performance"


class EpisodesConfig(StageConfig):
    env: EnvConfig = Field(default_factory=ThreeBoxesConfig, description="the task (default: the experiment's env)")
    episodes: int = Field(20, ge=1)
    episodes_per_shard: int = Field(10, ge=1, description="episodes per job; shards run on several workers at once")
    pickers: int | None = Field(None, ge=1, description="default: the policy's own (teacher: 2 cloth, 3 boxes; else 1)")
    horizon: int | None = Field(None, ge=1, description="actions per episode; default: 1 for teachers, env.horizon else")
    variant_offset: int = Field(0, ge=0, description="episode i uses task variant variant_offset + i")
    images: bool = Field(True, description="log the camera image of every state")
    step_seconds: float = Field(1.0, gt=0, description="log time between states in the MCAP file")


Policy = Callable[[Any, np.random.Generator], np.ndarray]


class EpisodeStage(Stage):
    """Shared by the three kinds, which differ only in the policy and its defaults."""

    Config = EpisodesConfig
    source: ClassVar[str]
    #: Distinct random streams per kind, so random data and demos never share draws.
    stream: ClassVar[int]

    def policy(self) -> Policy:
        raise NotImplementedError

    def default_pickers(self) -> int:
        return 1

    def default_horizon(self) -> int:
        return self.config.env.horizon

    @property
    def pickers(self) -> int:
        return self.config.pickers or self.default_pickers()

    @property
    def horizon(self) -> int:
        return self.config.horizon or self.default_horizon()

    def shards(self, upstream):
        c = self.config
        starts = list(range(0, c.episodes, c.episodes_per_shard))
        return [Shard(i, len(starts), {"start": s, "stop": min(s + c.episodes_per_shard, c.episodes)})
                for i, s in enumerate(starts)]

    def run(self, ctx: StageContext) -> dict[str, Any]:
        c = self.config
        start, stop = ctx.shard.params["start"], ctx.shard.params["stop"]
        env_cfg = c.env.model_copy(update={"horizon": self.horizon})
        if not c.images:
            env_cfg = env_cfg.model_copy(update={"camera": env_cfg.camera.model_copy(update={"render": False})})
        step_ns = round(c.step_seconds * 1e9)
        finals, firsts = [], []
        with make_env(env_cfg, self.pickers, seed=self.seed) as env, TrajectoryWriter(
            ctx.output_dir / EPISODES_FILE, task=c.env.task, source=self.source, step_seconds=c.step_seconds,
            metadata={"pickers": str(self.pickers), "horizon": str(self.horizon), "kind": self.kind},
            start_time_ns=start * (self.horizon + 1) * step_ns,
        ) as log:
            for n, i in enumerate(range(start, stop)):
                variant = env.sampler(c.variant_offset + i)
                rng = np.random.default_rng([self.seed, self.stream, i])
                policy = self.policy()
                ts = env.reset(variant)
                log.begin_episode(i, num_pickers=self.pickers, variant=variant.model_dump(mode="json"), seed=self.seed,
                                  morphology=morphology(self.pickers))
                log_observation(log, ts.observation)
                for _ in range(self.horizon):
                    action = np.asarray(policy(env, rng), dtype=np.float64)
                    ts = env.step(action)
                    log.step(action, reward=float(ts.reward), performance=env.performance(),
                             normalized_performance=env.normalized_performance())
                    log_observation(log, ts.observation)
                finals.append(env.normalized_performance())
                firsts.append(env.initial_performance)
                log.end_episode(performance=env.performance(), normalized_performance=finals[-1])
                ctx.progress(n + 1, stop - start, "episodes", p_hat=float(np.mean(finals)))
        return {"episodes": stop - start, "transitions": (stop - start) * self.horizon, "final_normalized": finals}

    def merge(self, ctx: MergeContext) -> dict[str, Any]:
        episodes = merge_files([d / EPISODES_FILE for d in ctx.shard_dirs], ctx.output_dir / EPISODES_FILE)
        finals = [v for m in ctx.shard_metrics for v in m["final_normalized"]]
        summary = performance_summary(finals)
        comparison_histogram({self.source: finals}, ctx.output_dir / "normalized_performance.png",
                  title=f"{self.kind} ({self.config.env.task}, {self.pickers} picker(s)): "
                        f"{summary['mean']:.3f} ± {summary['std']:.3f}, n={summary['n']}")
        (ctx.output_dir / "episodes.json").write_text(json.dumps({"final_normalized_performance": finals}))
        return {
            "episodes": episodes,
            "transitions": sum(m["transitions"] for m in ctx.shard_metrics),
            "task": self.config.env.task,
            "pickers": self.pickers,
            "horizon": self.horizon,
            PERF_KEY: summary,
        }


def morphology(pickers: int) -> str:
    """The episode's morphology as the MCAP files name it."""
    return f"{pickers} picker{'s' if pickers > 1 else ''}"


def log_observation(log: TrajectoryWriter, obs: dict[str, np.ndarray]) -> None:
    """One state of an episode; ThreeBoxes' particles are its boxes, so they are also logged as
    objects (poses Foxglove draws)."""
    boxes = log.task == "three_boxes"
    log.observe(particles=obs["particles"], image=obs.get("image"), pickers=obs["pickers"],
                objects=obs["particles"] if boxes else None)


@register
class TeacherDemos(EpisodeStage):
    """The n-picker scripted teacher, one step per episode: D_teacher (its states are the goals
    the conversion stage matches)."""

    kind = "teacher_demos"
    source = "teacher"
    stream = 1

    def policy(self) -> Policy:
        return teacher_policy(self.config.env.task)

    def default_pickers(self) -> int:
        return TEACHER_PICKERS[self.config.env.task]

    def default_horizon(self) -> int:
        return 1


class RandomDataConfig(EpisodesConfig):
    pick_jitter: float = Field(0.5, ge=0, le=2, description="pick points are a random particle (box) moved uniformly "
                                                            "within this multiple of the grasp radius (0: the paper's; "
                                                            "above 1 some picks just miss, which teaches the model "
                                                            "where grasping ends)")
    uniform_pick_fraction: float = Field(0.2, ge=0, le=1, description="share of picks uniform in the action bounds, "
                                                                      "mostly grasping nothing (0: the paper's); the "
                                                                      "planner proposes such picks, the model must "
                                                                      "have seen what they do")


@register
class RandomData(EpisodeStage):
    """Random pick-and-place in the student's morphology: what the dynamics model learns from."""

    kind = "random_data"
    Config = RandomDataConfig
    source = "random"
    stream = 2

    def policy(self) -> Policy:
        c = self.config
        return lambda env, rng: random_action(env, rng, c.pick_jitter, c.uniform_pick_fraction)


@register
class Demo1p(EpisodeStage):
    """The best simple one-picker script per task: D_demo1p, the baseline dataset."""

    kind = "demo1p"
    source = "demo1p"
    stream = 3

    def policy(self) -> Policy:
        return one_picker_policy(self.config.env.task)
