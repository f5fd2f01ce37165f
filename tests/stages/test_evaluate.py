"""The evaluate stage for real: datasets made by the datagen stages, an untrained image policy,
MuJoCo rollouts, MCAP files, a box plot and videos on disk."""

from __future__ import annotations

import json
import textwrap
from contextlib import nullcontext
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydantic import ValidationError
from rich.console import Console

from orchestrator.config import resolve
from orchestrator.embedded import run_embedded
from workers.context import MergeContext, StageContext
from workers.models.image_policy import ImagePolicy, PolicyConfig
from workers.sim import ThreeBoxesConfig, VariantSampler, make_env
from workers.sim.policies import one_picker_policy
from workers.stages.base import Stage, Upstream
from workers.stages.datagen import RandomData, TeacherDemos
from workers.stages.evaluate import Evaluate, EvaluateConfig
from workers.trajlog import TrajectoryReader
from workers.video import RolloutVideo, VideoConfig

import workers.stages.builtin  # noqa: F401

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_stage(stage: Stage, root: Path, name: str, inputs: dict[str, list[Path]] | None = None) -> tuple[Path, dict]:
    """Shards, their jobs and the merge, as the scheduler and workers would run them."""
    inputs = inputs or {}
    out = root / f"{name}-test"
    upstream = {slot: [Upstream(p.name, "test", "fp", {}) for p in paths] for slot, paths in inputs.items()}
    common = dict(config=stage.config, seed=stage.seed, run_id="r", stage=name, job_id="j", inputs=inputs,
                  input_metrics={slot: [{} for _ in paths] for slot, paths in inputs.items()})
    shards = stage.shards(upstream)
    out.mkdir(parents=True)
    if shards is None:
        return out, stage.run(StageContext(**common, output_dir=out))
    dirs, metrics = [], []
    for shard in shards:
        d = root / f"{name}.shards" / f"{shard.index:05d}"
        d.mkdir(parents=True)
        metrics.append(stage.run(StageContext(**common, output_dir=d, shard=shard)))
        dirs.append(d)
    return out, stage.merge(MergeContext(**common, output_dir=out, shard_dirs=dirs, shard_metrics=metrics))


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("datasets")
    env = ThreeBoxesConfig()
    teacher, _ = run_stage(TeacherDemos(TeacherDemos.Config(env=env, episodes=3, episodes_per_shard=2)), root, "teacher_demos")
    random, _ = run_stage(RandomData(RandomData.Config(env=env, episodes=4, episodes_per_shard=2, images=False)), root,
                          "random_data")
    return [teacher, random]


@pytest.fixture(scope="module")
def policy(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("policy")
    ImagePolicy.untrained(PolicyConfig(num_pickers=1, image_size=32, task="three_boxes"), seed=3).save(directory)
    return directory


def evaluate(tmp_path: Path, policy: Path | None, datasets: list[Path], **config) -> tuple[Path, dict]:
    cfg = EvaluateConfig(env=ThreeBoxesConfig(), **{"seeds": (100, 201), "episodes_per_seed": 2, **config})
    inputs = {"policy": [policy] if policy else [], "datasets": datasets}
    return run_stage(Evaluate(cfg), tmp_path, "evaluate", inputs)


def test_policy_rollouts_are_sharded_by_seed_logged_plotted_and_filmed(tmp_path, policy, datasets):
    out, m = evaluate(tmp_path, policy, datasets, video_episodes=1)
    assert len(list((tmp_path / "evaluate.shards").iterdir())) == 2

    with TrajectoryReader(out / "episodes.mcap") as r:
        episodes = list(r.episodes())
        assert not r.truncated and r.metadata["source"] == "evaluate"
    assert [e.index for e in episodes] == [0, 1, 2, 3]
    assert [e.seed for e in episodes] == [100, 100, 201, 201]
    assert all(e.variant["index"] >= 100_000 and e.variant["seed"] == e.seed for e in episodes)
    e = episodes[0]
    assert e.source == "evaluate" and e.num_pickers == 1 and e.actions.shape == (3, 6)
    assert e.images.shape == (4, 32, 32, 3) and np.all(np.abs(e.actions) <= 1)
    finals = [ep.final_normalized_performance for ep in episodes]

    perf = m["normalized_performance"]
    assert set(perf) == {"mean", "std", "median", "p25", "p75", "n"} and perf["n"] == 4
    assert perf["mean"] == pytest.approx(np.mean(finals)) and perf["p75"] == pytest.approx(np.percentile(finals, 75))
    assert m["episodes"] == 4 and m["seeds"] == [100, 201] and m["per_seed"]["201"]["n"] == 2
    assert [row["label"] for row in m["rows"]] == ["MAIL policy", "D_teacher", "D_random"]
    assert [row["input"] for row in m["rows"]] == [policy.name, "teacher_demos-test", "random_data-test"]
    teacher = m["rows"][1]
    assert teacher["pickers"] == 3 and teacher["normalized_performance"]["n"] == 3
    assert teacher["normalized_performance"]["mean"] > 0.9 > m["rows"][2]["normalized_performance"]["mean"]

    assert (out / "normalized_performance.png").read_bytes()[:8] == PNG_MAGIC
    details = json.loads((out / "evaluation.json").read_text())
    assert [r["final"] for r in details["rollouts"]] == finals and len(details["values"]["D_random"]) == 4

    assert sorted(p.name for p in out.glob("rollout_*.mp4")) == ["rollout_00.mp4"]
    frames = read_frames(out / "rollout_00.mp4")
    hold = round(VideoConfig().hold_s * VideoConfig().fps)
    assert len(frames) >= 4 * hold and frames[0].shape == (320, 320, 3)  # the 4 states, and any carries
    assert np.stack(frames).std() > 1  # a scene, not a blank frame


def read_frames(path: Path) -> list[np.ndarray]:
    video = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = video.read()
        if not ok:
            break
        frames.append(frame)
    video.release()
    return frames


def test_a_video_shows_the_carries_and_recording_changes_nothing(tmp_path):
    cfg = ThreeBoxesConfig()
    video_cfg = VideoConfig(width=160, height=120, fps=10, hold_s=0.5, frame_every=10)

    def roll_out(record: bool) -> tuple[float, int, int]:
        moving = 0
        with make_env(cfg, 1) as env:
            env.reset(VariantSampler(cfg, 7)(0))
            policy, rng = one_picker_policy("three_boxes"), np.random.default_rng(0)
            with RolloutVideo(env, tmp_path / "v.mp4", video_cfg, title="test") if record else nullcontext() as video:
                for t in range(env.horizon):
                    if video:
                        video.state(t, env.normalized_performance())
                    env.step(policy(env, rng))
                    moving += env.last_pick_place.moving_steps
            return env.normalized_performance(), moving, video.frames if video else 0

    recorded, moving, written = roll_out(True)
    plain, moving_plain, _ = roll_out(False)
    assert recorded == plain > 0.3 and moving == moving_plain > 0
    frames = read_frames(tmp_path / "v.mp4")
    assert len(frames) == written == 3 * 5 + moving // 10
    assert frames[0].shape == (120, 160, 3)


def test_same_seeds_give_the_same_rollouts_however_sharded(tmp_path, policy):
    _, sharded = evaluate(tmp_path / "a", policy, [], video_episodes=0)
    one_job = Evaluate(EvaluateConfig(env=ThreeBoxesConfig(), seeds=(100, 201), episodes_per_seed=2, video_episodes=0))
    (tmp_path / "b").mkdir()
    whole = one_job.run(StageContext(config=one_job.config, seed=0, run_id="r", stage="evaluate", job_id="j",
                                     output_dir=tmp_path / "b", inputs={"policy": [policy]}, input_metrics={}))
    assert whole["rows"] == sharded["rows"] and whole["per_seed"] == sharded["per_seed"]

    def actions(path):
        with TrajectoryReader(path, topics=set()) as r:
            return [e.actions for e in r.episodes()]

    for x, y in zip(actions(tmp_path / "a" / "evaluate-test" / "episodes.mcap"),
                    actions(tmp_path / "b" / "episodes.mcap"), strict=True):
        np.testing.assert_array_equal(x, y)
    other = json.loads((tmp_path / "b" / "evaluation.json").read_text())["rollouts"]
    assert [r["variant_index"] for r in other] == [100_000, 100_001] * 2


def test_datasets_alone_are_summarized_in_one_job(tmp_path, datasets):
    out, m = evaluate(tmp_path, None, datasets + [datasets[1]])
    assert not (tmp_path / "evaluate.shards").exists()
    assert "normalized_performance" not in m and not (out / "episodes.mcap").exists()
    assert [row["label"] for row in m["rows"]] == ["D_teacher", "D_random", "D_random (2)"]
    assert (out / "normalized_performance.png").read_bytes()[:8] == PNG_MAGIC


def test_bad_inputs_are_refused_with_the_reason(tmp_path, policy, datasets):
    with pytest.raises(ValueError, match="nothing to evaluate"):
        evaluate(tmp_path / "a", None, [])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="has no episodes.mcap"):
        evaluate(tmp_path / "b", None, [tmp_path / "empty"])
    small = tmp_path / "small_policy"
    ImagePolicy.untrained(PolicyConfig(num_pickers=1, image_size=16)).save(small)
    with pytest.raises(ValueError, match="takes 16x16 images"):
        evaluate(tmp_path / "c", small, [])
    folder = tmp_path / "fold_policy"
    ImagePolicy.untrained(PolicyConfig(num_pickers=1, task="cloth_fold")).save(folder)
    with pytest.raises(ValueError, match="trained on task 'cloth_fold'"):
        evaluate(tmp_path / "d", folder, [])
    with pytest.raises(ValidationError, match="repeated"):
        EvaluateConfig(seeds=(1, 2, 1))


def test_yaml_wires_dataset_stages_and_the_report_shows_the_paper_table(tmp_path):
    (tmp_path / "exp.yaml").write_text(textwrap.dedent("""
        name: boxes_eval
        env: {task: three_boxes}
        stages:
          teacher_demos: {episodes: 2, episodes_per_shard: 2}
          demo1p: {episodes: 2, episodes_per_shard: 2}
          evaluate:
            inputs: {datasets: [teacher_demos, demo1p]}
        """))
    console = Console(file=open(tmp_path / "progress.txt", "a"), width=160)
    code = run_embedded(resolve(str(tmp_path / "exp.yaml")), artifacts=str(tmp_path / "artifacts"), workers=2,
                        console=console)
    run_dir = next((tmp_path / "artifacts" / "runs").iterdir())
    report = json.loads((run_dir / "report.json").read_text())
    assert code == 0, report
    rows = report["stages"]["evaluate"]["metrics"]["rows"]
    assert [r["label"] for r in rows] == ["D_teacher", "D_demo1p"]
    assert rows[0]["normalized_performance"] == report["stages"]["teacher_demos"]["metrics"]["normalized_performance"]
    md = (run_dir / "report.md").read_text()
    assert "## Normalized performance (three_boxes)" in md
    assert "| D_teacher (`teacher_demos`) |" in md and "| D_demo1p (`demo1p`) |" in md
    link = f"../../{report['stages']['evaluate']['artifact']}/normalized_performance.png"
    assert f"]({link})" in md and (run_dir / link).is_file()
