"""Small models, real ThreeBoxes transitions and demonstrations, so every model test runs in about a
second."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from workers.context import StageContext  # noqa: E402
from workers.models.dynamics import ModelConfig  # noqa: E402
from workers.sim import default_task_config, make_env  # noqa: E402
from workers.sim.policies import random_action  # noqa: E402
from workers.stages.base import Shard  # noqa: E402
from workers.stages.datagen import EPISODES_FILE, Demo1p, EpisodesConfig  # noqa: E402
from workers.trajlog import TrajectoryReader  # noqa: E402

torch.set_num_threads(1)

BOXES = default_task_config("three_boxes", camera={"render": False})


def small_config(**overrides) -> ModelConfig:
    fields = dict(architecture="cnn_lstm", num_particles=12, num_pickers=1, conv_channels=8, conv_layers=2,
                  kernel_size=3, hidden_size=16, head="carry", head_hidden=16, head_layers=2, centroid_input=True,
                  position_scale=0.1, displacement_scale=(0.2, 0.2, 0.05),
                  action_low=(-0.5, -0.5, 0.0), action_high=(0.5, 0.5, 0.4))
    return ModelConfig(**{**fields, **overrides})


def random_batch(cfg: ModelConfig, batch: int = 4, steps: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Episodes (B, T+1, N, 3) near the ground and normalized actions (B, T, 6k)."""
    g = torch.Generator().manual_seed(seed)
    particles = 0.1 * torch.randn(batch, steps + 1, cfg.num_particles, 3, generator=g) + torch.tensor([0.0, 0.0, 0.05])
    actions = 2 * torch.rand(batch, steps, cfg.action_dim, generator=g) - 1
    return particles, actions


@pytest.fixture(scope="session")
def box_episodes() -> tuple[np.ndarray, np.ndarray]:
    """Eight real random-action ThreeBoxes episodes: particles (8, 4, 3, 3), actions (8, 3, 6)."""
    particles, actions = [], []
    with make_env(BOXES, 1, seed=0) as env:
        for i in range(8):
            rng = np.random.default_rng(i)
            ts = env.reset(env.sampler(i))
            states, acts = [ts.observation["particles"]], []
            for _ in range(BOXES.horizon):
                acts.append(random_action(env, rng))
                states.append(env.step(acts[-1]).observation["particles"])
            particles.append(states)
            actions.append(acts)
    return np.asarray(particles, np.float32), np.asarray(actions, np.float32)


@pytest.fixture(scope="session")
def demos(tmp_path_factory) -> list:
    """Four scripted one-picker ThreeBoxes episodes, written and read back as the stage reads them."""
    out = tmp_path_factory.mktemp("demo1p")
    cfg = EpisodesConfig(env=default_task_config("three_boxes"), episodes=4)
    ctx = StageContext(config=cfg, seed=0, run_id="r", stage="demo1p", job_id="j", output_dir=out, inputs={},
                       input_metrics={}, shard=Shard(0, 1, {"start": 0, "stop": 4}))
    Demo1p(cfg).run(ctx)
    with TrajectoryReader(out / EPISODES_FILE) as reader:
        return list(reader.episodes())
