"""The dynamics stage for real: random data simulated by spawned workers, then trained on."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from rich.console import Console

from orchestrator.config import resolve
from orchestrator.embedded import run_embedded
from workers.models.predictor import DynamicsPredictor
from workers.models.transitions import EpisodeArrays
from workers.sim import default_task_config
from workers.stages.dynamics import Dynamics, DynamicsConfig

import workers.stages.builtin  # noqa: F401

EXPERIMENT = """
    name: dynamics_small
    env: {task: three_boxes}
    stages:
      # the paper's random picks (every one grasps): the bar below is for that data
      random_data: {episodes: 40, episodes_per_shard: 20, images: false, pick_jitter: 0.0, uniform_pick_fraction: 0.0}
      dynamics: {epochs: 80, patience: 80, batch_size: 8, throughput_population: 50, torch_threads: 1}
      cloth_data:
        kind: random_data
        env: {task: cloth_fold, cloth: {resolution: 8}}
        episodes: 6
        episodes_per_shard: 6
        images: false
      cloth_dynamics:
        kind: dynamics
        inputs: {data: cloth_data}
        env: {task: cloth_fold, cloth: {resolution: 8}}
        epochs: 3
        throughput_population: 20
        torch_threads: 1
    """


def run(tmp_path, body: str) -> dict:
    path = tmp_path / "exp.yaml"
    path.write_text(textwrap.dedent(body))
    console = Console(file=open(tmp_path / "progress.txt", "a"), width=160)
    code = run_embedded(resolve(str(path)), artifacts=str(tmp_path / "artifacts"), workers=2, console=console)
    run_dir = next((tmp_path / "artifacts" / "runs").iterdir())
    report = json.loads((run_dir / "report.json").read_text())
    assert code == 0, report
    return report


def test_random_data_trains_a_model_that_beats_standing_still(tmp_path):
    report = run(tmp_path, EXPERIMENT)
    boxes = report["stages"]["dynamics"]
    m = boxes["metrics"]
    one_step = m["heldout"]["one_step"]
    assert one_step["transitions"] == 8 * 3 and m["training"]["val_episodes"] == 8
    assert m["error_l2"] == one_step["model"]["l2"] and m["no_motion_l2"] == one_step["true_motion"] > 0
    assert m["error_l2"] < 0.5 * m["true_motion"]
    assert m["heldout"]["open_loop"]["model"]["l2"] < m["heldout"]["open_loop"]["no_motion"]["l2"]
    assert m["training"]["best_epoch"] >= 1 and len(m["training"]["curves"]["validation"]) == m["training"]["epochs_run"]
    assert m["transitions_per_s"] > 0 and m["peak_rss_mb"] > 0
    assert {"model.pt", "model.json", "metrics.json", "training_curve.png"} <= set(boxes["files"])

    out = tmp_path / "artifacts" / boxes["artifact"]
    predictor = DynamicsPredictor.load(out, device="cpu")
    start = np.array([[0.4, 0.0, 0.025], [0.55, 0.0, 0.025], [0.7, 0.0, 0.025]], np.float32)
    assert predictor.rollout(start, np.zeros((5, 3, 6), np.float32)).shape == (5, 3, 3, 3)
    assert predictor.model.cfg.carry_scope == "grasped"  # boxes are rigid: the task's default

    cloth = report["stages"]["cloth_dynamics"]["metrics"]
    assert cloth["task"] == "cloth_fold" and cloth["heldout"]["one_step"]["transitions"] == 3
    assert cloth["training"]["epochs_run"] == 3 and np.isfinite(cloth["error_chamfer"])
    cloth_model = DynamicsPredictor.load(tmp_path / "artifacts" / report["stages"]["cloth_dynamics"]["artifact"]).model
    assert cloth_model.cfg.num_particles == 64 and cloth_model.cfg.carry_scope == "patch"


def test_the_carry_scope_defaults_by_task_and_yields_to_the_config():
    def scope(task: str, **fields) -> str:
        cfg = DynamicsConfig(env=default_task_config(task), **fields)
        return cfg.net_config(3, 1, position_scale=0.1, displacement_scale=(0.1, 0.1, 0.1)).carry_scope
    assert [scope(t) for t in ("three_boxes", "cloth_fold", "dry_cloth")] == ["grasped", "patch", "patch"]
    assert scope("three_boxes", carry_scope="patch") == "patch" and scope("dry_cloth", carry_scope="grasped") == "grasped"


def test_stillness_without_a_grasp_reaches_the_model_and_needs_the_grasp_rule():
    cfg = DynamicsConfig(env=default_task_config("dry_cloth"), still_without_grasp=True)
    assert cfg.net_config(3, 1, position_scale=0.1, displacement_scale=(0.1, 0.1, 0.1)).still_without_grasp
    with pytest.raises(ValueError, match="needs grasp_input: true"):
        DynamicsConfig(env=default_task_config("dry_cloth"), still_without_grasp=True, grasp_input=False)


def test_data_of_another_task_or_size_is_refused():
    particles = np.zeros((2, 4, 64, 3), np.float32)
    data = EpisodeArrays(particles, np.zeros((2, 3, 6), np.float32), task="cloth_fold")
    stage = Dynamics(DynamicsConfig(env=default_task_config("dry_cloth")))
    with pytest.raises(ValueError, match="task 'cloth_fold'"):
        stage._check_data(data)
    stage = Dynamics(DynamicsConfig(env=default_task_config("cloth_fold")))  # 16 x 16 by default
    with pytest.raises(ValueError, match="64 particles"):
        stage._check_data(data)
