"""report.md's paper-style results table, from a run's report as `build_report` shapes it."""

from __future__ import annotations

from orchestrator.report import render_markdown


def summary(mean: float, n: int = 4) -> dict:
    return {"mean": mean, "std": 0.05, "median": mean + 0.01, "p25": mean - 0.1, "p75": mean + 0.1, "n": n}


def stage(kind: str, artifact: str, metrics: dict, files: tuple[str, ...] = (), status: str = "succeeded") -> dict:
    return {"kind": kind, "status": status, "fingerprint": "f", "cached": False, "artifact": artifact,
            "metrics": metrics, "files": list(files), "error": None, "duration_s": 1.0}


def report(stages: dict) -> dict:
    return {"run_id": "r1", "name": "exp", "status": "succeeded", "sweep_id": None, "sweep_point": {},
            "error": None, "stages": stages}


def dry_cloth_run() -> dict:
    rows = [
        {"row": "policy", "label": "MAIL policy", "input": "dmfd-aa", "pickers": 1,
         "normalized_performance": summary(0.612, n=100)},
        {"row": "teacher", "label": "D_teacher", "input": "teacher_demos-bb", "pickers": 2,
         "normalized_performance": summary(0.9)},
        {"row": "random", "label": "D_random", "input": "random_data-cc", "pickers": 1,
         "normalized_performance": summary(0.01)},
    ]
    return report({
        "teacher_demos": stage("teacher_demos", "stages/teacher_demos-bb", {"task": "dry_cloth",
                                                                          "normalized_performance": summary(0.9)}),
        "random_data": stage("random_data", "stages/random_data-cc", {"task": "dry_cloth",
                                                                    "normalized_performance": summary(0.01)}),
        "demo1p": stage("demo1p", "stages/demo1p-dd", {"task": "dry_cloth", "normalized_performance": summary(0.45)}),
        "dmfd": stage("dmfd", "stages/dmfd-aa", {}),
        "evaluate": stage("evaluate", "stages/evaluate-ee",
                          {"task": "dry_cloth", "rows": rows, "box_plot": "normalized_performance.png",
                           "normalized_performance": rows[0]["normalized_performance"]},
                          files=("normalized_performance.png", "episodes.mcap")),
    })


def table(md: str) -> list[str]:
    start = md.index("## Normalized performance")
    return [line for line in md[start:].splitlines() if line.startswith("| ") and "---" not in line]


def test_policy_and_datasets_are_tabled_in_the_papers_order_with_the_papers_numbers_apart():
    md = render_markdown(dry_cloth_run())
    assert "## Normalized performance (dry_cloth)" in md
    header, *rows = table(md)
    assert header.startswith("| | 25th pct | mean ± std | median | 75th pct | n | paper")
    assert rows == [
        "| MAIL policy (`dmfd`) | 0.512 | 0.612 ± 0.050 | 0.622 | 0.712 | 100 | ≈0.82 (mean) |",
        "| D_demo1p (`demo1p`) | 0.350 | 0.450 ± 0.050 | 0.460 | 0.550 | 4 | 0.344 / 0.484 ± 0.169 / 0.446 / 0.641 |",
        "| D_teacher (`teacher_demos`) | 0.800 | 0.900 ± 0.050 | 0.910 | 1.000 | 4 | 0.696 / 0.744 ± 0.068 / 0.724 / 0.785 |",
        "| D_random (`random_data`) | -0.090 | 0.010 ± 0.050 | 0.020 | 0.110 | 4 | 0.000 / 0.003 ± 0.088 / 0.000 / 0.000 |",
    ]
    assert "SAC-DrQ ≈0.58" in md
    assert "![evaluate: normalized performance](../../stages/evaluate-ee/normalized_performance.png)" in md


def test_a_task_the_paper_has_no_numbers_for_gets_dashes_and_no_run_without_episodes_gets_a_table():
    run = report({"teacher_demos": stage("teacher_demos", "stages/teacher_demos-bb",
                                         {"task": "three_boxes", "normalized_performance": summary(1.0)}),
                  "random_data": stage("random_data", None, {}, status="running")})
    header, *rows = table(render_markdown(run))
    assert rows == ["| D_teacher (`teacher_demos`) | 0.900 | 1.000 ± 0.050 | 1.010 | 1.100 | 4 | — |"]
    assert "Normalized performance (" not in render_markdown(report({"dynamics": stage("dynamics", "stages/d-1", {})}))


def test_a_policy_without_episodes_shows_n_zero_and_unfinished_evaluations_are_left_out():
    run = dry_cloth_run()
    run["stages"]["evaluate"]["metrics"]["rows"][0]["normalized_performance"] = {
        "mean": float("nan"), "std": float("nan"), "median": float("nan"), "p25": float("nan"), "p75": float("nan"), "n": 0}
    assert "| MAIL policy (`dmfd`) |  | | | | 0 | ≈0.82 (mean) |" in render_markdown(run)
    run["stages"]["evaluate"].update(status="running", files=[])
    md = render_markdown(run)
    assert "MAIL policy" not in md and "| D_teacher (`teacher_demos`) |" in md and "evaluate-ee/normalized" not in md


def test_a_dataset_with_nothing_kept_reads_as_empty_in_the_stage_table():
    """convert's D_student is empty when no attempt passes the threshold: its summary has no
    numbers (NaN becomes null in JSON), and the report must still render."""
    empty = {"mean": None, "std": None, "median": None, "p25": None, "p75": None, "n": 0}
    md = render_markdown(report({"convert": stage("convert", "stages/c-1", {"normalized_performance": empty})}))
    assert "| convert | convert | succeeded | no |" in md and "— (n=0)" in md
