"""The `dmfd` stage: train the student's image policy with DMfD (`workers.models.dmfd`) from the
demonstration dataset(s) the config names, exploring in the true simulator.

Inputs are stage outputs holding ``episodes.mcap``: `student` (the convert stage's D_student, by
default) and `demo1p`; ``demos:`` in the config picks which pre-fill the replay buffer, and in
what ratio. A job that dies resumes from its last checkpoint (``ctx.load_checkpoint``): same
environment-step counter, same curves, fresh episodes.

Outputs: ``policy.pt`` + ``policy.json`` (the best validated actor, `ImagePolicy.load` reads
them), ``learning_curve.png``, ``training.mcap`` (every training episode since the job last
started, source ``dmfd``), ``metrics.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from workers.context import StageContext
from workers.models.dmfd import DMfDConfig, Learner
from workers.models.predictor import pick_device
from workers.plots import learning_curve
from workers.sim import make_env
from workers.sim.turn import turned_copies
from workers.sim.vector_env import EnvResult, VectorEnv
from workers.sim.variants import TaskVariant
from workers.stages.base import Input, Stage
from workers.stages.datagen import EPISODES_FILE, log_observation, morphology
from workers.stages.registry import register
from workers.trajlog import Episode, TrajectoryReader, TrajectoryWriter

TRAINING_FILE = "training.mcap"
CURVE_FILE = "learning_curve.png"
METRICS_FILE = "metrics.json"


def read_demos(directory: Path, source: str, cfg: DMfDConfig) -> list[Episode]:
    """The complete episodes of one dataset, checked against the student this stage trains."""
    path = Path(directory) / EPISODES_FILE
    if not path.is_file():
        raise FileNotFoundError(f"demos: input {source!r} ({directory}) has no {EPISODES_FILE}")
    with TrajectoryReader(path) as reader:
        episodes = [e for e in reader.episodes() if e.complete and e.num_steps > 0]
    size = cfg.env.camera.width
    for e in episodes:
        if e.task != cfg.env.task:
            raise ValueError(f"demos: {source} episode {e.index} is of task {e.task!r}, env.task is {cfg.env.task!r}")
        if e.num_pickers != cfg.pickers:
            raise ValueError(f"demos: {source} episode {e.index} has {e.num_pickers} picker(s), the student (pickers) "
                             f"has {cfg.pickers}")
        if e.images is None or e.images.shape[1:] != (size, size, 3):
            got = None if e.images is None else e.images.shape[1:]
            raise ValueError(f"demos: {source} episode {e.index} has images {got}, the policy takes ({size}, {size}, 3): "
                             f"log images with the env's camera")
    if not episodes:
        raise ValueError(f"demos: input {source!r} ({path}) holds no complete episode")
    return episodes


def select_demos(by_source: dict[str, list[Episode]], weights: dict[str, float], total: int | None,
                 rng: np.random.Generator) -> list[Episode]:
    """Episodes drawn from each source in the ratio of ``weights``: ``total`` of them, or as many
    as the scarcest source allows."""
    if not weights:
        return []
    if total is None:
        total = int(min(len(by_source[s]) / w for s, w in weights.items()) + 1e-9)
    chosen: list[Episode] = []
    for source, w in weights.items():
        n = round(w * total)
        have = by_source[source]
        if n > len(have):
            raise ValueError(f"demos: demo_episodes {total} at weight {w:.3g} needs {n} {source} episodes, the input has "
                             f"{len(have)}")
        chosen += [have[i] for i in sorted(rng.choice(len(have), n, replace=False))]
    return chosen


class _TrainingLog:
    """Writes each finished training episode to training.mcap as datagen writes its episodes."""

    def __init__(self, writer: TrajectoryWriter, cfg: DMfDConfig, seed: int):
        self.writer, self.cfg, self.seed = writer, cfg, seed

    def __call__(self, index: int, variant: TaskVariant, observations: list[dict[str, np.ndarray]],
                 results: list[EnvResult], actions: np.ndarray) -> None:
        log, k = self.writer, self.cfg.pickers
        log.begin_episode(index, num_pickers=k, variant=variant.model_dump(mode="json"), seed=self.seed,
                          morphology=morphology(k))
        log_observation(self.writer, observations[0])
        for action, result in zip(actions, results):
            log.step(action, reward=result.reward, performance=result.performance,
                     normalized_performance=result.normalized_performance)
            log_observation(self.writer, result.observation)
        log.end_episode(performance=results[-1].performance, normalized_performance=results[-1].normalized_performance)


@register
class DMfD(Stage):
    """Advantage-weighted actor-critic with exploration, from demonstrations, on images."""

    kind = "dmfd"
    Config = DMfDConfig
    inputs = {
        "student": Input(default="convert", optional=True, doc="D_student: the convert stage's episodes.mcap"),
        "demo1p": Input(default="demo1p", optional=True, doc="scripted one-picker demonstrations (a baseline)"),
    }

    def run(self, ctx: StageContext) -> dict[str, Any]:
        c: DMfDConfig = self.config
        if c.torch_threads is not None:
            torch.set_num_threads(c.torch_threads)
        device = pick_device(c.device)
        seed = int(np.random.default_rng([self.seed, c.seed]).integers(2**31))
        demos = self._demos(ctx, np.random.default_rng([seed, 5]))
        turned = []
        if c.demo_turns:
            with make_env(c.env, c.pickers, seed=self.seed) as env:
                turned = turned_copies(demos, env, c.demo_turns, c.demo_turn_deg, np.random.default_rng([seed, 6]))
            ctx.log(f"{len(turned)} turned copies of the {len(demos)} demonstrations")
            demos = demos + turned

        with VectorEnv(c.env, c.pickers, c.num_envs, seed=self.seed) as venv, TrajectoryWriter(
            ctx.output_dir / TRAINING_FILE, task=c.env.task, source="dmfd",
            metadata={"pickers": str(c.pickers), "horizon": str(venv.spec.horizon), "kind": self.kind},
        ) as writer:
            state_dim = 3 * len(venv.spec.key_point_ids) + 3 * c.pickers
            learner = Learner(c, demos, venv.spec.key_point_ids, state_dim, seed, device)
            checkpoint = ctx.load_checkpoint()
            resumed_at = resumed_updates = None
            if checkpoint is not None:
                learner.restore(checkpoint)
                resumed_at, resumed_updates = learner.env_steps, learner.agent.updates
                ctx.log(f"resumed from a checkpoint at {resumed_at} env steps, {resumed_updates} updates "
                        f"({learner.pretrain_done} of them pretraining)")
            ctx.log(f"{len(demos)} demonstration episodes ({learner.demo_transitions} transitions) pre-fill the buffer")
            learner.train(venv, ctx, sink=_TrainingLog(writer, c, self.seed))
            policy = learner.best_policy()
            final = learner.evaluate(venv, policy)
        policy.save(ctx.output_dir)

        metrics = {**learner.summary(final), "task": c.env.task, "pickers": c.pickers, "demos": c.demo_weights,
                   "resumed_at_env_steps": resumed_at, "resumed_at_updates": resumed_updates, "device": str(device),
                   "turned_demo_episodes": len(turned)}
        best = learner.best
        learning_curve(
            {"validation (deterministic)": ([p["env_steps"] for p in learner.curve],
                                            [p["normalized_performance"] for p in learner.curve]),
             "training episodes": ([p["env_steps"] for p in learner.training_curve],
                                   [p["normalized_performance"] for p in learner.training_curve])},
            ctx.output_dir / CURVE_FILE, best=(best["env_steps"], best["normalized_performance"]),
            title=f"dmfd on {c.env.task} ({c.pickers} picker(s), demos {c.demos}): final "
                  f"{metrics['normalized_performance']['mean']:.3f} over {len(final)} held-out variants")
        (ctx.output_dir / METRICS_FILE).write_text(json.dumps(metrics, indent=2))
        return metrics

    def _demos(self, ctx: StageContext, rng: np.random.Generator) -> list[Episode]:
        c: DMfDConfig = self.config
        weights = c.demo_weights
        by_source = {}
        for source in weights:
            dirs = ctx.inputs.get(source) or []
            if len(dirs) != 1:
                raise ValueError(f"demos: {source} needs input {source!r} to be one stage, it has {len(dirs)} (add a "
                                 f"stage named {self.inputs[source].default!r} or set inputs.{source})")
            by_source[source] = read_demos(dirs[0], source, c)
        return select_demos(by_source, weights, c.demo_episodes, rng)
