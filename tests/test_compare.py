"""`mail-lfd report RUN [RUN ...]` / `report SWEEP`: runs compared side by side (orchestrator/compare.py).

A real sweep (two ThreeBoxes data-only runs, the embedded orchestrator, SQLite, MCAP) for the
dataset rows and the sweep id; hand-built run directories for policies, learning curves and tasks
the sweep does not reach (a full dmfd + evaluate run is minutes).
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest
import yaml
from rich.console import Console

from orchestrator.cli import main
from orchestrator.compare import (CompareError, build_comparison, comparison_json, differing_keys, expand_ids,
                                  flatten, write_comparison, _jsonable)
from orchestrator.config import resolve
from orchestrator.embedded import run_embedded
from orchestrator.report import PAPER
from orchestrator.store.artifacts import ArtifactStore

import workers.stages.builtin  # noqa: F401

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

SWEEP = """
    name: boxes_cmp
    env: {task: three_boxes}
    stages:
      teacher_demos: {episodes: 2, episodes_per_shard: 2}
      random_data: {episodes: 2, episodes_per_shard: 2, variant_offset: 100}
    """


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """Two real runs of one sweep: stages.teacher_demos.episodes=2,3."""
    root = tmp_path_factory.mktemp("sweep")
    path = root / "exp.yaml"
    path.write_text(textwrap.dedent(SWEEP))
    art = root / "artifacts"
    with open(root / "progress.txt", "w") as f:
        code = run_embedded(resolve(str(path), sweeps=["stages.teacher_demos.episodes=2,3"]), artifacts=str(art),
                            workers=2, console=Console(file=f, width=160))
    assert code == 0
    reports = [json.loads(p.read_text()) for p in sorted((art / "runs").glob("*/report.json"))]
    assert len(reports) == 2 and reports[0]["sweep_id"] and reports[0]["sweep_id"] == reports[1]["sweep_id"]
    return art, reports[0]["sweep_id"], {r["run_id"]: r for r in reports}


def md_rows(md: str, task: str) -> tuple[list[str], list[list[str]]]:
    start = md.index(f"## Normalized performance ({task})")
    lines = [line for line in md[start:].split("\n\n", 2)[1].splitlines() if "---" not in line]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    return cells[0], cells[1:]


def test_a_sweep_id_expands_to_its_runs_with_one_row_per_run_and_dataset(sweep, tmp_path, capsys):
    art, sweep_id, reports = sweep
    out = tmp_path / "cmp"
    assert main(["report", sweep_id, "--artifacts", str(art), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (out / "comparison.md").read_text() in printed
    assert main(["report", sweep_id, "--artifacts", str(art), "--out", str(out / "comparison.md")]) == 2
    assert capsys.readouterr().err.strip() == f"error: the comparison's directory: {out / 'comparison.md'} is a file, not a directory"

    data = json.loads((out / "comparison.json").read_text())
    assert {r["run_id"] for r in data["runs"]} == set(reports)
    assert all(r["sweep_id"] == sweep_id for r in data["runs"])
    # the only config difference is the swept key, and it is a column of every row
    assert data["differing_config_keys"] == ["stages.teacher_demos.episodes"]
    pairs = sorted((r["run_id"], r["stage"]) for r in data["rows"])
    assert pairs == sorted((run, stage) for run in reports for stage in ("teacher_demos", "random_data"))
    for r in data["rows"]:
        report_stage = reports[r["run_id"]]["stages"][r["stage"]]
        assert r["task"] == "three_boxes" and r["paper"] is None
        assert r["normalized_performance"] == report_stage["metrics"]["normalized_performance"]
        assert set(r["config"]) == {"stages.teacher_demos.episodes"}
        if r["stage"] == "teacher_demos":
            assert r["config"]["stages.teacher_demos.episodes"] == r["normalized_performance"]["n"]
        # every episode's value, read from the stage output, agrees with the summary
        values = data["episodes"][str(r["index"])]
        assert len(values) == r["normalized_performance"]["n"]
        assert sum(values) / len(values) == pytest.approx(r["normalized_performance"]["mean"])
    assert sorted(r["config"]["stages.teacher_demos.episodes"] for r in data["rows"] if r["stage"] == "teacher_demos") == [2, 3]

    header, rows = md_rows((out / "comparison.md").read_text(), "three_boxes")
    assert "`stages.teacher_demos.episodes`" in header and "paper (25th / mean ± std / median / 75th)" in header
    assert len(rows) == 4
    column = header.index("`stages.teacher_demos.episodes`")
    assert sorted(row[column] for row in rows if row[2] == "D_teacher") == ["2", "3"]
    assert [row[2] for row in rows] == ["D_teacher", "D_teacher", "D_random", "D_random"]  # datasets side by side

    assert data["figures"]["three_boxes"] == ["performance_three_boxes.png", "box_three_boxes.png"]
    for name in data["figures"]["three_boxes"]:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
        assert f"]({name})" in (out / "comparison.md").read_text()


def test_the_default_output_directory_is_named_after_the_sweep_and_two_run_ids_equal_the_sweep(sweep):
    art, sweep_id, reports = sweep
    store = ArtifactStore(art)
    assert sorted(expand_ids(store, [sweep_id])) == sorted(reports)
    directory, comp = write_comparison(store, [sweep_id])
    assert directory == art / "reports" / sweep_id and (directory / "comparison.md").is_file()
    # naming the runs (and the sweep again) compares the same runs, each once
    _, by_ids = write_comparison(store, [*reports, sweep_id], out=art / "reports" / "by-ids")
    assert [r.run_id for r in by_ids.runs] == list(reports)
    assert len(by_ids.rows) == len(comp.rows) == 4


def test_the_json_round_trips(sweep, tmp_path):
    art, sweep_id, _ = sweep
    directory, comp = write_comparison(ArtifactStore(art), [sweep_id], out=tmp_path)
    text = (directory / "comparison.json").read_text()
    assert json.loads(text) == json.loads(json.dumps(_jsonable(comparison_json(comp)), default=str))
    assert json.dumps(json.loads(text), indent=2) == text


def test_an_unknown_id_names_itself_and_what_exists(sweep, capsys):
    art, sweep_id, reports = sweep
    run = next(iter(reports))
    assert main(["report", run, "nope-123", "--artifacts", str(art)]) == 2
    err = capsys.readouterr().err
    assert "nope-123" in err and run in err and sweep_id in err and "Traceback" not in err
    assert main(["report", "../etc", "--artifacts", str(art)]) == 2
    assert "not a run or sweep id" in capsys.readouterr().err
    with pytest.raises(CompareError, match="there are no runs there"):
        expand_ids(ArtifactStore(art.parent / "empty"), ["x"])


def test_one_run_id_alone_still_prints_its_report(sweep, capsys):
    art, _, reports = sweep
    run = next(iter(reports))
    assert main(["report", run, "--artifacts", str(art)]) == 0
    assert capsys.readouterr().out.startswith(f"# Run `{run}`")
    assert main(["report", run, "--artifacts", str(art), "--compare"]) == 0
    assert capsys.readouterr().out.startswith("# Comparison of 1 run(s)")
    assert (art / "reports" / run / "comparison.json").is_file()


# ------------------------------------------------------------------ hand-built runs: policies, tasks


def summary(mean: float, n: int = 4, std: float = 0.05) -> dict:
    return {"mean": mean, "std": std, "median": mean, "p25": mean - 0.1, "p75": mean + 0.1, "n": n}


def make_run(art: Path, run_id: str, task: str, config: dict, stages: dict, sweep_id: str | None = None,
             files: dict[str, dict[str, object]] | None = None, created: float = 0.0) -> None:
    (art / "runs" / run_id).mkdir(parents=True)
    report = {"run_id": run_id, "name": config.get("name", "exp"), "status": "succeeded", "sweep_id": sweep_id,
              "sweep_point": {}, "created": created, "error": "", "stages": {
                  name: {"kind": kind, "status": "succeeded", "fingerprint": "f", "cached": False,
                         "artifact": f"stages/{kind}-{run_id}", "metrics": {"task": task, **metrics}, "files": []}
                  for name, (kind, metrics) in stages.items()}}
    (art / "runs" / run_id / "report.json").write_text(json.dumps(report))
    (art / "runs" / run_id / "config.yaml").write_text(yaml.safe_dump({"env": {"task": task}, **config}))
    for artifact, contents in (files or {}).items():
        d = art / "stages" / f"{artifact}-{run_id}"
        d.mkdir(parents=True)
        for name, value in contents.items():
            (d / name).write_text(json.dumps(value))


def dry_cloth(art: Path, run_id: str, lr: float, with_episodes: bool, sweep_id: str | None = "sweep-dc",
              created: float = 0.0) -> None:
    curve = [{"env_steps": s, "normalized_performance": p} for s, p in ((500, 0.1), (1000, 0.3 + lr), (1500, 0.4))]
    stages = {
        "teacher_demos": ("teacher_demos", {"normalized_performance": summary(0.9)}),
        "convert": ("convert", {"normalized_performance": summary(0.5)}),
        "dmfd": ("dmfd", {"normalized_performance": summary(0.4, n=6), "learning_curve": curve}),
        "evaluate": ("evaluate", {"rows": [
            {"row": "policy", "label": "MAIL policy", "input": f"dmfd-{run_id}", "normalized_performance": summary(0.6, n=3)},
            {"row": "teacher", "label": "D_teacher", "input": f"teacher_demos-{run_id}",
             "normalized_performance": summary(0.9)}]}),
    }
    files = {"teacher_demos": {"episodes.json": {"final_normalized_performance": [0.8, 0.9, 0.9, 1.0]}},
             "convert": {"conversions.json": [{"final_normalized": v, "kept": v > 0.2} for v in (0.1, 0.4, 0.5, 0.6, 0.5)]}}
    if with_episodes:
        files["evaluate"] = {"evaluation.json": {"rollouts": [{"final": v, "seed": 1} for v in (0.5, 0.6, 0.7)],
                                                 "values": {"MAIL policy": [0.5, 0.6, 0.7]}}}
    make_run(art, run_id, "dry_cloth", {"name": "dc", "stages": {"dmfd": {"lr": lr, "batch": 32}}}, stages,
             sweep_id=sweep_id, files=files, created=created)


@pytest.fixture
def mixed(tmp_path):
    art = tmp_path / "artifacts"
    dry_cloth(art, "dc-a", 0.001, with_episodes=True, created=1.0)
    dry_cloth(art, "dc-b", 0.01, with_episodes=False, created=2.0)
    make_run(art, "tb-c", "three_boxes", {"name": "tb", "stages": {"dmfd": {"batch": 32}}},
             {"random_data": ("random_data", {"normalized_performance": summary(0.02, n=2)})})
    return art


def test_runs_of_two_tasks_are_grouped_with_policies_curves_and_the_papers_numbers(mixed):
    directory, comp = write_comparison(ArtifactStore(mixed), ["dc-a", "dc-b", "tb-c"])
    assert directory.name.startswith("compare-")
    assert comp.differing == ["env.task", "name", "stages.dmfd.lr"]  # batch is the same everywhere
    md = (directory / "comparison.md").read_text()

    header, rows = md_rows(md, "dry_cloth")
    lr, paper = header.index("`stages.dmfd.lr`"), header.index("paper (25th / mean ± std / median / 75th)")
    assert [(r[0], r[2], r[3]) for r in rows] == [
        ("1", "MAIL policy", "`evaluate`"), ("2", "MAIL policy", "`evaluate`"),
        ("1", "DMfD final validation", "`dmfd`"), ("2", "DMfD final validation", "`dmfd`"),
        ("1", "D_student", "`convert`"), ("2", "D_student", "`convert`"),
        ("1", "D_teacher", "`teacher_demos`"), ("2", "D_teacher", "`teacher_demos`")]
    assert [r[lr] for r in rows] == ["0.001", "0.01"] * 4
    assert [r[paper] for r in rows] == ([PAPER[("dry_cloth", "policy")].text()] * 2 + ["—"] * 2
                                        + [PAPER[("dry_cloth", "student")].text()] * 2
                                        + [PAPER[("dry_cloth", "teacher")].text()] * 2)
    assert "SAC-DrQ ≈0.58" in md
    header, rows = md_rows(md, "three_boxes")
    assert [(r[0], r[2], r[lr]) for r in rows] == [("3", "D_random", "—")]  # no dmfd.lr in that run's config

    data = json.loads((directory / "comparison.json").read_text())
    assert set(data["learning_curves"]["dry_cloth"]) == {comp.runs[0].label, comp.runs[1].label}
    assert data["learning_curves"]["dry_cloth"][comp.runs[1].label][1]["normalized_performance"] == pytest.approx(0.31)
    # per-episode values: datasets from their stage outputs, the policy from evaluation.json where it exists
    by = {(r["run_id"], r["stage"]): r for r in data["rows"]}
    assert data["episodes"][str(by["dc-a", "evaluate"]["index"])] == [0.5, 0.6, 0.7]
    assert data["episodes"][str(by["dc-a", "convert"]["index"])] == [0.4, 0.5, 0.6, 0.5]
    assert not by["dc-b", "evaluate"]["episodes_available"] and str(by["dc-b", "evaluate"]["index"]) not in data["episodes"]
    assert any("MAIL policy of run #2" in n and "box plot" in n for n in data["notes"])
    assert any("MAIL policy of run #2" in n for n in md.split("## Notes")[1].splitlines())

    assert data["figures"] == {"dry_cloth": ["performance_dry_cloth.png", "box_dry_cloth.png",
                                             "learning_curves_dry_cloth.png"],
                               "three_boxes": ["performance_three_boxes.png"]}
    assert any("three_boxes: no per-episode values for D_random" in n for n in data["notes"])
    for files in data["figures"].values():
        for name in files:
            assert (directory / name).read_bytes()[:8] == PNG_MAGIC


def test_a_sweep_expands_from_the_reports_when_there_is_no_state_database(mixed, tmp_path, capsys):
    assert main(["report", "sweep-dc", "--artifacts", str(mixed), "--out", str(tmp_path / "o")]) == 0
    data = json.loads((tmp_path / "o" / "comparison.json").read_text())
    assert [r["run_id"] for r in data["runs"]] == ["dc-a", "dc-b"]
    assert data["differing_config_keys"] == ["stages.dmfd.lr"]
    assert "comparison of 2 run(s)" in capsys.readouterr().err


def test_a_failed_stage_is_left_out_and_a_run_with_nothing_finished_gets_a_note(mixed):
    report = json.loads((mixed / "runs" / "dc-b" / "report.json").read_text())
    for s in report["stages"].values():
        s["status"] = "failed"
    report["status"] = "failed"
    (mixed / "runs" / "dc-b" / "report.json").write_text(json.dumps(report))
    comp = build_comparison(ArtifactStore(mixed), ["dc-a", "dc-b"])
    assert {r["run_id"] for r in comp.rows} == {"dc-a"}
    assert any("dc-b" in n and "no finished stage" in n for n in comp.notes)


def test_config_keys_are_flattened_and_only_differences_kept():
    a = flatten({"env": {"task": "x", "cloth": {"resolution": 12}}, "seeds": [1, 2], "seed": 0})
    assert a == {"env.task": "x", "env.cloth.resolution": 12, "seeds": [1, 2], "seed": 0}
    b = {**a, "seeds": [1, 3]}
    c = {k: v for k, v in a.items() if k != "env.cloth.resolution"}
    assert differing_keys([a, a]) == []
    assert differing_keys([a, b]) == ["seeds"]
    assert differing_keys([a, c]) == ["env.cloth.resolution"]
    assert differing_keys([a, {**a, "seed": None}]) == ["seed"]
