"""The evaluate stage: the trained policy on held-out task variants, next to the datasets it is
compared with, in the statistics and box plot the paper reports.

Policy evaluation follows the paper (DMfD's protocol): for each evaluation seed, `episodes_per_seed`
episodes of `env.horizon` actions, the policy acting deterministically on the camera image; the
statistic is each episode's final normalized performance. One shard runs one seed.

Held-out variants: seed s's episode j starts from variant `variant_offset + j` of the sampler
seeded with s. Training data never meets these: the datagen stages draw from the sampler seeded
with the experiment's seed, at indices from 0 (and 1000.. for random data), and DMfD validates
on indices from 10,000; evaluation starts at 100,000 by default, so both the sampler seed and
the index differ from any training variant's. Every rollout's variant (seed, index) is logged.

Datasets (any stage output holding `episodes.mcap`: teacher demos, random data, D_demo1p, the
converted D_student) are summarized from their logged final performances, so one table and one
plot place policy and datasets side by side.
"""

from __future__ import annotations

import json
import shutil
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, field_validator

from workers.context import MergeContext, StageContext
from workers.models.image_policy import ImagePolicy
from workers.plots import box_plot
from workers.sim import ThreeBoxesConfig, VariantSampler, make_env
from workers.stages.base import Input, Shard, Stage, StageConfig
from workers.stages.datagen import EPISODES_FILE, PERF_KEY, log_observation, morphology
from workers.stages.envconfig import EnvConfig
from workers.stages.registry import register
from workers.stats import performance_summary
from workers.trajlog import TrajectoryReader, TrajectoryWriter, merge_files
from workers.video import RolloutVideo, VideoConfig

SOURCE = "evaluate"
BOX_PLOT_FILE = "normalized_performance.png"
DETAILS_FILE = "evaluation.json"
VIDEO_PATTERN = "rollout_{:02d}.mp4"

#: The policy's row label; a dataset's is D_<source> after the source its MCAP file logs
#: (teacher, random, demo1p, student), the paper's names for the datasets.
POLICY_LABEL = "MAIL policy"


class EvaluateConfig(StageConfig):
    execution_only = frozenset({"device"})

    env: EnvConfig = Field(default_factory=ThreeBoxesConfig, description="the task (default: the experiment's env)")
    seeds: tuple[int, ...] = Field((100, 201, 302, 403, 504), min_length=1,
                                   description="evaluation seeds (the paper's five); one shard each")
    episodes_per_seed: int = Field(20, ge=1, description="episodes per seed (the paper: 20, 100 in all)")
    variant_offset: int = Field(100_000, ge=0,
                                description="seed s's episode j uses variant variant_offset + j of the sampler "
                                            "seeded with s; keep it above every training variant index")
    video_episodes: int = Field(2, ge=0, description="the first this many rollouts are also written as rollout_XX.mp4")
    video: VideoConfig = VideoConfig()
    step_seconds: float = Field(1.0, gt=0, description="log time between states in the MCAP file")
    device: str = Field("cpu", description="torch device the policy runs on")

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, seeds: tuple[int, ...]) -> tuple[int, ...]:
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        if repeated:
            raise ValueError(f"evaluation seeds must be distinct; repeated: {repeated}")
        return seeds


@register
class Evaluate(Stage):
    """The policy's final normalized performance on held-out variants, with the datasets'."""

    kind = "evaluate"
    Config = EvaluateConfig
    inputs = {
        "policy": Input(default="dmfd", optional=True, doc="a trained image policy (policy.pt + policy.json)"),
        "datasets": Input(many=True, optional=True,
                          doc="stage outputs holding episodes.mcap, summarized next to the policy"),
    }

    def shards(self, upstream):
        if not upstream.get("policy"):
            return None
        seeds = self.config.seeds
        return [Shard(i, len(seeds), {"seed": s, "position": i}) for i, s in enumerate(seeds)]

    def run(self, ctx: StageContext) -> dict[str, Any]:
        has_policy = bool(ctx.inputs.get("policy"))
        if ctx.shard is not None:
            return {"rollouts": self._roll_out(ctx, [(ctx.shard.params["position"], ctx.shard.params["seed"])],
                                               ctx.output_dir)}
        if not has_policy and not ctx.inputs.get("datasets"):
            raise ValueError("evaluate has nothing to evaluate: give it a policy (inputs.policy, default the "
                             "'dmfd' stage) or datasets (inputs.datasets: [stage, ...])")
        rollouts = self._roll_out(ctx, list(enumerate(self.config.seeds)), ctx.output_dir) if has_policy else []
        return self._summarize(ctx, rollouts)

    def merge(self, ctx: MergeContext) -> dict[str, Any]:
        merge_files([d / EPISODES_FILE for d in ctx.shard_dirs], ctx.output_dir / EPISODES_FILE)
        for d in ctx.shard_dirs:
            for video in sorted(d.glob("rollout_*.mp4")):
                shutil.copy2(video, ctx.output_dir / video.name)
        return self._summarize(ctx, [r for m in ctx.shard_metrics for r in m["rollouts"]])

    # ------------------------------------------------------------------ policy rollouts
    def _roll_out(self, ctx: StageContext, seeds: list[tuple[int, int]], out_dir: Path) -> list[dict[str, Any]]:
        """Every episode of these (position, seed) pairs, logged to one MCAP file; the first
        `video_episodes` of the whole evaluation also to videos."""
        c = self.config
        if not c.env.camera.render:
            raise ValueError("evaluate needs camera images for the policy: env.camera.render must be true")
        policy = ImagePolicy.load(ctx.input("policy"), device=c.device)
        self._check_policy(policy)
        k, horizon = policy.num_pickers, c.env.horizon
        first = seeds[0][0] * c.episodes_per_seed
        rollouts: list[dict[str, Any]] = []
        total = len(seeds) * c.episodes_per_seed
        with make_env(c.env, k) as env, TrajectoryWriter(
            out_dir / EPISODES_FILE, task=c.env.task, source=SOURCE, step_seconds=c.step_seconds,
            metadata={"pickers": str(k), "horizon": str(horizon), "kind": self.kind},
            start_time_ns=first * (horizon + 1) * round(c.step_seconds * 1e9),
        ) as log:
            for position, seed in seeds:
                sampler = VariantSampler(c.env, seed)
                for j in range(c.episodes_per_seed):
                    index = position * c.episodes_per_seed + j
                    variant = sampler(c.variant_offset + j)
                    ts = env.reset(variant)
                    log.begin_episode(index, num_pickers=k, variant=variant.model_dump(mode="json"), seed=seed,
                                      morphology=morphology(k))
                    video = RolloutVideo(env, out_dir / VIDEO_PATTERN.format(index), c.video,
                                         title=f"seed {seed} episode {j}") if index < c.video_episodes else None
                    with video or nullcontext():
                        log_observation(log, ts.observation)
                        for t in range(horizon):
                            if video:
                                video.state(t, env.normalized_performance())
                            action = policy.act(ts.observation["image"])
                            ts = env.step(action)
                            log.step(action, reward=float(ts.reward), performance=env.performance(),
                                     normalized_performance=env.normalized_performance())
                            log_observation(log, ts.observation)
                        final = env.normalized_performance()
                        if video:
                            video.state(horizon, final)
                    log.end_episode(performance=env.performance(), normalized_performance=final)
                    rollouts.append({"episode": index, "seed": seed, "variant_index": variant.index, "pickers": k,
                                     "final": final})
                    ctx.progress(len(rollouts), total, "episodes", p_hat=float(np.mean([r["final"] for r in rollouts])))
        return rollouts

    def _check_policy(self, policy: ImagePolicy) -> None:
        env, cam = self.config.env, self.config.env.camera
        if policy.config.task and policy.config.task != env.task:
            raise ValueError(f"the policy was trained on task {policy.config.task!r}, but evaluate's env is {env.task!r}")
        if (cam.width, cam.height) != (policy.image_size, policy.image_size):
            raise ValueError(f"the policy takes {policy.image_size}x{policy.image_size} images, but evaluate's camera "
                             f"renders {cam.width}x{cam.height}: set env.camera.width/height to {policy.image_size}")

    # ------------------------------------------------------------------ summary
    def _summarize(self, ctx: StageContext, rollouts: list[dict[str, Any]]) -> dict[str, Any]:
        c = self.config
        rows: list[dict[str, Any]] = []
        values: dict[str, list[float]] = {}
        if rollouts:
            finals = [r["final"] for r in rollouts]
            rows.append({"row": "policy", "label": POLICY_LABEL, "input": ctx.input("policy").name,
                         "pickers": rollouts[0]["pickers"],
                         PERF_KEY: performance_summary(finals)})
            values[rows[-1]["label"]] = finals
        for directory in ctx.inputs.get("datasets", []):
            row, finals = self._dataset_row(directory)
            row["label"] = _unique(row["label"], values)
            rows.append(row)
            values[row["label"]] = finals
        box_plot(values, ctx.output_dir / BOX_PLOT_FILE,
                 title=f"{c.env.task}: final normalized performance"
                       + (f" (policy: {len(c.seeds)} seeds x {c.episodes_per_seed} episodes)" if rollouts else ""))
        (ctx.output_dir / DETAILS_FILE).write_text(json.dumps({"rollouts": rollouts, "values": values}))
        metrics: dict[str, Any] = {"task": c.env.task, "rows": rows, "box_plot": BOX_PLOT_FILE}
        if rollouts:
            metrics.update({
                "episodes": len(rollouts),
                "seeds": list(c.seeds),
                "per_seed": {str(s): performance_summary([r["final"] for r in rollouts if r["seed"] == s])
                             for s in c.seeds},
                PERF_KEY: rows[0][PERF_KEY],
            })
        return metrics

    def _dataset_row(self, directory: Path) -> tuple[dict[str, Any], list[float]]:
        path = directory / EPISODES_FILE
        if not path.is_file():
            raise ValueError(f"dataset input {directory.name!r} has no {EPISODES_FILE}: not an episode-producing stage")
        with TrajectoryReader(path, topics=set()) as reader:
            task, source = reader.metadata.get("task"), reader.metadata.get("source", "")
            episodes = list(reader.episodes(include_incomplete=False))
        if task != self.config.env.task:
            raise ValueError(f"dataset {directory.name!r} holds {task!r} episodes, but evaluate's env is "
                             f"{self.config.env.task!r}")
        finals = [e.final_normalized_performance for e in episodes]
        if not finals:
            raise ValueError(f"dataset {directory.name!r} has no complete episodes")
        row = {"row": source, "label": f"D_{source}", "input": directory.name,
               "pickers": episodes[0].num_pickers, PERF_KEY: performance_summary(finals)}
        return row, finals


def _unique(label: str, taken: dict[str, Any]) -> str:
    """Two datasets of one kind (e.g. two random-data stages) get numbered labels."""
    n, out = 1, label
    while out in taken:
        n += 1
        out = f"{label} ({n})"
    return out
