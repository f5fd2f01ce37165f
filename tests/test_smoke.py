"""`configs/smoke.yaml` end to end: every stage at toy size, through the embedded service."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from tests.stages.test_datagen import run

ROOT = Path(__file__).resolve().parents[1]


def test_every_stage_runs_end_to_end_and_the_report_has_the_table(tmp_path):
    shutil.copy(ROOT / "configs" / "smoke.yaml", tmp_path / "smoke.yaml")
    report = run(tmp_path, (tmp_path / "smoke.yaml").read_text())
    stages = report["stages"]
    assert list(stages) == ["teacher_demos", "random_data", "demo1p", "dynamics", "convert", "dmfd", "evaluate",
                            "deploy"]
    assert all(s["status"] == "succeeded" for s in stages.values()), {k: s["error"] for k, s in stages.items()}
    assert stages["convert"]["metrics"]["kept_fraction"] == 1.0
    assert {"policy.pt", "policy.json", "learning_curve.png", "training.mcap"} <= set(stages["dmfd"]["files"])
    evaluate = stages["evaluate"]
    assert {"normalized_performance.png", "episodes.mcap", "rollout_00.mp4"} <= set(evaluate["files"])
    assert evaluate["metrics"]["normalized_performance"]["n"] == 4
    deploy = stages["deploy"]["metrics"]
    assert deploy["normalized_performance"]["n"] == 1 and deploy["pickers"]["normalized_performance"]["n"] == 1
    run_dir = next((tmp_path / "artifacts" / "runs").iterdir())
    markdown = (run_dir / "report.md").read_text()
    assert "MAIL policy" in markdown and "D_student" in markdown and "D_teacher" in markdown
    assert json.loads((run_dir / "report.json").read_text())["status"] == "succeeded"
