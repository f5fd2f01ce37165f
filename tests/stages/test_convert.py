"""The convert stage for real: spawned workers, MuJoCo, the learned model or the simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.stages.test_datagen import run
from workers.trajlog import TrajectoryReader

BOXES_ORACLE = """
    name: boxes_convert
    env: {task: three_boxes}
    stages:
      teacher_demos: {episodes: 2, episodes_per_shard: 2}
      demo1p: {episodes: 2, episodes_per_shard: 2}
      convert:
        model: simulator
        pickers: 1
        demos_per_shard: 1
        keep_threshold: 0.5
        park_idle_pickers: true
        planner: {budget: 240, iterations: 2}
    """


def test_convert_shards_resimulates_logs_every_attempt_and_keeps_the_good_ones(tmp_path):
    report = run(tmp_path, BOXES_ORACLE)
    art = tmp_path / "artifacts"
    stage = report["stages"]["convert"]
    m = stage["metrics"]
    assert m["demos"] == 2 and m["pickers"] == 1 and m["teacher_pickers"] == 3
    assert {"normalized_performance.png", "episodes.mcap", "attempts.mcap", "conversions.json"} <= set(stage["files"])
    records = json.loads((art / stage["artifact"] / "conversions.json").read_text())
    assert [r["teacher_demo"] for r in records] == [0, 1]
    assert all(r["kept"] == (r["final_normalized"] > 0.5) for r in records)
    assert all(r["optimized"] and len(r["plan_costs"]) == 3 for r in records)  # mpc: one plan per student step
    with TrajectoryReader(art / stage["artifact"] / "attempts.mcap") as r:
        attempts = list(r.episodes())
    with TrajectoryReader(art / stage["artifact"] / "episodes.mcap") as r:
        kept = list(r.episodes())
    assert len(attempts) == 2 and m["episodes"] == len(kept) == sum(r["kept"] for r in records)
    a = attempts[0]
    assert a.num_pickers == 1 and a.actions.shape == (3, 6) and a.images.shape == (4, 32, 32, 3)
    assert a.infos[0]["kept"] == records[0]["kept"]
    assert a.final_normalized_performance == pytest.approx(records[0]["final_normalized"])
    # the teacher's and the one-picker demos' statistics sit next to D_student's
    assert set(m["comparison"]) == {"student", "attempts", "teacher", "demo1p"}
    assert m["comparison"]["teacher"]["mean"] > 0.95
    assert m["comparison"]["attempts"]["n"] == 2
    assert m["kept_fraction"] == pytest.approx(len(kept) / 2)
    # re-running the logged actions in a fresh simulator gives the logged outcome
    from workers.sim import ThreeBoxesConfig, TaskVariant, make_env
    with make_env(ThreeBoxesConfig(camera={"render": False}), 1) as env:
        env.reset(TaskVariant.model_validate(a.variant))
        for action in a.actions:
            env.step(action.astype(np.float64))
        assert env.normalized_performance() == pytest.approx(a.final_normalized_performance, abs=1e-4)
    # every pick that grasps a box lies on it (snap_picks), every other one picks and places at a
    # corner of the action bounds (park_idle_pickers): the planner's sampling noise is gone
    low, high = env.action_space.low, env.action_space.high
    for e in attempts:
        for t, action in enumerate(e.actions):
            (pick,), (place,) = env.action_space.decode(action.astype(np.float64))
            nearest = np.linalg.norm(e.objects[t] - pick, axis=1).min()
            corner = np.all(np.isclose(pick, low, atol=1e-6) | np.isclose(pick, high, atol=1e-6))
            assert nearest < 1e-5 or (corner and np.allclose(place, pick, atol=1e-6)), (e.index, t, nearest)


BOXES_LEARNED = """
    name: boxes_convert_learned
    env: {task: three_boxes, camera: {render: false}}
    stages:
      teacher_demos: {episodes: 2, episodes_per_shard: 2, images: false}
      random_data: {episodes: 16, episodes_per_shard: 16, variant_offset: 100, images: false}
      dynamics: {epochs: 2, batch_size: 8, throughput_population: 8, throughput_repeats: 1}
      convert:
        images: false
        planner: {mode: open_loop, budget: 600, iterations: 2}
    """


def test_convert_plans_with_the_learned_dynamics(tmp_path):
    report = run(tmp_path, BOXES_LEARNED)
    m = report["stages"]["convert"]["metrics"]
    assert m["pickers"] == 1 and m["mode"] == "open_loop" and m["optimizer"] == "cem"
    records = json.loads((tmp_path / "artifacts" / report["stages"]["convert"]["artifact"] / "conversions.json").read_text())
    assert all(len(r["plan_costs"]) == 1 and r["evaluations"] == 600 // 3 // 2 * 2 for r in records)  # open loop: one plan
    assert m["seconds_per_demo"]["n"] == 2
    assert "random" in m["comparison"] and "demo1p" not in m["comparison"]


CLOTH_PADDED = """
    name: pad
    env: {task: three_boxes}
    stages:
      teacher_demos: {episodes: 2, episodes_per_shard: 2}
      convert: {pickers: 3}
    """


def test_a_student_with_as_many_pickers_pads_the_teachers_actions_without_optimizing(tmp_path):
    report = run(tmp_path, CLOTH_PADDED)
    m = report["stages"]["convert"]["metrics"]
    records = json.loads((tmp_path / "artifacts" / report["stages"]["convert"]["artifact"] / "conversions.json").read_text())
    assert all(not r["optimized"] and r["evaluations"] == 0 for r in records)
    assert [r["final_normalized"] for r in records] == pytest.approx([r["teacher_final_normalized"] for r in records],
                                                                     abs=1e-3)
    assert m["kept_fraction"] == 1.0


def test_a_warm_started_conversion_searches_around_each_teachers_step(tmp_path):
    warm = BOXES_LEARNED.replace("planner: {mode: open_loop, budget: 600, iterations: 2}",
                                 "planner: {mode: open_loop, budget: 600, iterations: 2, warm_start: teacher, "
                                 "warm_start_std: 0.0001}")
    report = run(tmp_path, warm)
    art = tmp_path / "artifacts"
    with TrajectoryReader(art / report["stages"]["teacher_demos"]["artifact"] / "episodes.mcap") as r:
        teacher = {e.index: e.actions[0] for e in r.episodes()}
    with TrajectoryReader(art / report["stages"]["convert"]["artifact"] / "attempts.mcap") as r:
        attempts = list(r.episodes())
    assert len(attempts) == 2
    for e in attempts:  # the first place is the teacher's three places' centroid (picks snap onto a box)
        np.testing.assert_allclose(e.actions[0][3:], teacher[e.index][9:].reshape(3, 3).mean(axis=0), atol=1e-3)
