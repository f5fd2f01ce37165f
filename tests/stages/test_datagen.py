"""The data-generation stages for real: spawned workers, MuJoCo, MCAP files on disk."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from rich.console import Console

from orchestrator.config import resolve
from orchestrator.embedded import run_embedded
from workers.trajlog import TrajectoryReader

import workers.stages.builtin  # noqa: F401


def run(tmp_path, body: str, *overrides: str) -> dict:
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "exp.yaml"
    path.write_text(textwrap.dedent(body))
    console = Console(file=open(tmp_path / "progress.txt", "a"), width=160)
    code = run_embedded(resolve(str(path), overrides=overrides), artifacts=str(tmp_path / "artifacts"), workers=2,
                        console=console)
    runs = sorted((tmp_path / "artifacts" / "runs").iterdir(), key=lambda p: p.stat().st_mtime)
    report = json.loads((runs[-1] / "report.json").read_text())
    assert code == 0, report
    return report


BOXES = """
    name: boxes_data
    env: {task: three_boxes}
    stages:
      teacher_demos: {episodes: 4, episodes_per_shard: 2}
      random_data: {episodes: 6, episodes_per_shard: 4, variant_offset: 100}
      demo1p: {episodes: 3, episodes_per_shard: 3}
    """


def test_three_boxes_datasets_are_logged_merged_and_summarized(tmp_path):
    report = run(tmp_path, BOXES)
    art = tmp_path / "artifacts"
    teacher = report["stages"]["teacher_demos"]
    assert teacher["metrics"]["episodes"] == 4 and teacher["metrics"]["pickers"] == 3
    assert teacher["metrics"]["normalized_performance"]["mean"] >= 0.95
    assert "normalized_performance.png" in teacher["files"]
    with TrajectoryReader(art / teacher["artifact"] / "episodes.mcap") as r:
        episodes = list(r.episodes())
        assert not r.truncated
    assert [e.index for e in episodes] == [0, 1, 2, 3]
    e = episodes[0]
    assert e.source == "teacher" and e.num_pickers == 3 and e.actions.shape == (1, 18)
    assert e.particles.shape == (2, 3, 3) and e.objects.shape == (2, 3, 3) and e.pickers.shape == (2, 3, 3)
    assert e.images.shape == (2, 32, 32, 3) and e.images.dtype == np.uint8 and e.images.std() > 0
    finals = [ep.final_normalized_performance for ep in episodes]
    assert np.mean(finals) == pytest.approx(teacher["metrics"]["normalized_performance"]["mean"])

    rand = report["stages"]["random_data"]["metrics"]
    assert rand["episodes"] == 6 and rand["transitions"] == 18 and rand["horizon"] == 3 and rand["pickers"] == 1
    assert abs(rand["normalized_performance"]["mean"]) < 0.5
    demo = report["stages"]["demo1p"]["metrics"]
    assert demo["pickers"] == 1 and demo["normalized_performance"]["mean"] >= 0.9


def test_episodes_do_not_depend_on_sharding_or_workers(tmp_path):
    a = run(tmp_path / "a", BOXES)
    b = run(tmp_path / "b", BOXES, "stages.random_data.episodes_per_shard=1")
    assert a["stages"]["random_data"]["fingerprint"] != b["stages"]["random_data"]["fingerprint"]

    def actions(root, report):
        with TrajectoryReader(root / "artifacts" / report["stages"]["random_data"]["artifact"] / "episodes.mcap") as r:
            return [e.actions for e in r.episodes()]

    for x, y in zip(actions(tmp_path / "a", a), actions(tmp_path / "b", b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_cloth_teacher_folds_at_small_resolution(tmp_path):
    report = run(tmp_path, """
        name: fold_data
        env: {task: cloth_fold, cloth: {resolution: 12}}
        stages:
          teacher_demos: {episodes: 2, episodes_per_shard: 1}
        """)
    metrics = report["stages"]["teacher_demos"]["metrics"]
    assert metrics["pickers"] == 2 and metrics["normalized_performance"]["mean"] >= 0.7
    with TrajectoryReader(tmp_path / "artifacts" / report["stages"]["teacher_demos"]["artifact"] / "episodes.mcap") as r:
        e = r.episode(1)
    assert e.particles.shape == (2, 144, 3) and e.objects is None
