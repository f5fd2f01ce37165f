"""The run directory's `report.json` and `report.md`, rewritten on every stage change so a
person (or `status`) looking at a run in progress sees where it is."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

from orchestrator.store.artifacts import ArtifactStore, run_key
from orchestrator.store.state import StateDB, loads
from workers.stats import summary_text

PERF_KEY = "normalized_performance"


@dataclass(frozen=True)
class PaperFigure:
    """A normalized performance the paper reports: a reference to compare with, never a result."""

    mean: float
    std: float | None = None
    p25: float | None = None
    median: float | None = None
    p75: float | None = None
    approximate: bool = False  # read off a plot, only the mean

    def text(self) -> str:
        if self.approximate:
            return f"≈{self.mean:.2f} (mean)"
        return f"{self.p25:.3f} / {self.mean:.3f} ± {self.std:.3f} / {self.median:.3f} / {self.p75:.3f}"


#: What the MAIL paper (seeds/mail_paper.tex, summarized in REFERENCE.md) reports, by (task, row).
#: "policy" is the final MAIL policy (100 rollouts over 5 seeds, read off the final-policy plot);
#: the DryCloth datasets are the dataset ablation table (tab:abl-dataset-performance), where
#: D_student is the paper's D_optim1p and D_teacher its D_demo2p.
PAPER: dict[tuple[str, str], PaperFigure] = {
    ("cloth_fold", "policy"): PaperFigure(0.81, approximate=True),
    ("dry_cloth", "policy"): PaperFigure(0.82, approximate=True),
    ("dry_cloth", "random"): PaperFigure(p25=0.000, mean=0.003, std=0.088, median=0.000, p75=0.000),
    ("dry_cloth", "demo1p"): PaperFigure(p25=0.344, mean=0.484, std=0.169, median=0.446, p75=0.641),
    ("dry_cloth", "teacher"): PaperFigure(p25=0.696, mean=0.744, std=0.068, median=0.724, p75=0.785),
    ("dry_cloth", "student"): PaperFigure(p25=0.351, mean=0.502, std=0.242, median=0.501, p75=0.702),
}
#: The paper's best baseline per task (final-policy comparison, read off the plot).
PAPER_BEST_BASELINE: dict[str, tuple[str, float]] = {"cloth_fold": ("SAC-DrQ", 0.70), "dry_cloth": ("SAC-DrQ", 0.58)}

#: Stage kinds whose episodes form a dataset the paper compares, and that dataset's row key.
DATASET_KINDS = {"convert": "student", "demo1p": "demo1p", "teacher_demos": "teacher", "random_data": "random"}
#: Table order, as the paper lists them: the policy first, then the datasets.
ROW_ORDER = ("policy", "student", "demo1p", "teacher", "random")


def build_report(db: StateDB, store: ArtifactStore, run_id: str) -> dict[str, Any] | None:
    run = db.one("SELECT * FROM runs WHERE run_id=?", (run_id,))
    if run is None:
        return None
    stages: dict[str, Any] = {}
    for rs in db.query("SELECT * FROM run_stages WHERE run_id=? ORDER BY position", (run_id,)):
        manifest = store.manifest(rs["artifact"]) if rs["artifact"] else None
        stages[rs["name"]] = {
            "kind": rs["kind"],
            "status": rs["status"],
            "fingerprint": rs["fingerprint"],
            "cached": bool(rs["cached"]),
            "artifact": rs["artifact"],
            "metrics": loads(rs["metrics_json"], {}),
            "files": manifest.get("files", []) if manifest else [],
            "error": rs["error"],
            "started": rs["started"],
            "finished": rs["finished"],
            "duration_s": (rs["finished"] - rs["started"]) if rs["started"] and rs["finished"] else None,
        }
    return {
        "run_id": run_id,
        "name": run["name"],
        "status": run["status"],
        "sweep_id": run["sweep_id"],
        "sweep_point": loads(run["point_json"], {}),
        "created": run["created"],
        "updated": time.time(),
        "error": run["error"],
        "artifact_root": store.root,
        "stages": stages,
    }


def render_markdown(report: dict[str, Any]) -> str:
    lines = [f"# Run `{report['run_id']}`", "", f"Experiment **{report['name']}**, status **{report['status']}**."]
    if report["sweep_id"]:
        point = ", ".join(f"`{k}={v}`" for k, v in report["sweep_point"].items())
        lines.append(f"Sweep `{report['sweep_id']}` point: {point}.")
    if report["error"]:
        lines += ["", "```", report["error"], "```"]
    lines += ["", "| stage | kind | status | cached | time (s) | normalized performance (mean ± std, n) |",
              "| --- | --- | --- | --- | --- | --- |"]
    for name, s in report["stages"].items():
        perf = s["metrics"].get(PERF_KEY)
        perf_text = summary_text(perf)
        duration = f"{s['duration_s']:.1f}" if s["duration_s"] is not None else ""
        lines.append(f"| {name} | {s['kind']} | {s['status']} | {'yes' if s['cached'] else 'no'} | {duration} | {perf_text} |")
    lines += _results(report)
    figures = [(name, f) for name, s in report["stages"].items() for f in s["files"] if f.endswith(".png")]
    if figures:
        lines += ["", "## Figures", ""]
        for name, f in figures:
            lines.append(f"![{name}: {f}](../../{report['stages'][name]['artifact']}/{f})")
    lines += ["", "Stage outputs are under `stages/` of the artifact root; `report.json` has every metric."]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class _Result:
    task: str
    row: str
    label: str
    summary: dict[str, Any]


def _results(report: dict[str, Any]) -> list[str]:
    """The paper-style table per task: the evaluated policy and every dataset of the run, our
    numbers next to the paper's, and the evaluate stage's box plot of the same numbers."""
    stages = report["stages"]
    stage_of_dir = {PurePosixPath(s["artifact"]).name: name for name, s in stages.items() if s["artifact"]}
    results: list[_Result] = []
    plots: list[tuple[str, str, str]] = []  # task, stage, link
    evaluated: set[str] = set()
    for name, s in stages.items():
        m = s["metrics"]
        if s["kind"] != "evaluate" or s["status"] != "succeeded" or "rows" not in m:
            continue
        for r in m["rows"]:
            evaluated.add(r["input"])
            source = stage_of_dir.get(r["input"])
            results.append(_Result(m["task"], r["row"], f"{r['label']} (`{source}`)" if source else r["label"], r[PERF_KEY]))
        if m.get("box_plot") in s["files"]:
            plots.append((m["task"], name, f"../../{s['artifact']}/{m['box_plot']}"))
    for name, s in stages.items():
        perf = s["metrics"].get(PERF_KEY)
        if (s["kind"] in DATASET_KINDS and s["status"] == "succeeded" and isinstance(perf, dict)
                and PurePosixPath(s["artifact"] or "").name not in evaluated):
            key = DATASET_KINDS[s["kind"]]
            results.append(_Result(s["metrics"].get("task", ""), key, f"D_{key} (`{name}`)", perf))
    lines: list[str] = []
    for task in dict.fromkeys(r.task for r in results):
        rows = sorted((r for r in results if r.task == task),
                      key=lambda r: ROW_ORDER.index(r.row) if r.row in ROW_ORDER else len(ROW_ORDER))
        lines += ["", f"## Normalized performance ({task or 'unknown task'})", "",
                  "| | 25th pct | mean ± std | median | 75th pct | n | paper (25th / mean ± std / median / 75th) |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            paper = PAPER.get((task, r.row))
            lines.append(f"| {r.label} | {_measured(r.summary)} | {paper.text() if paper else '—'} |")
        note = ("Measured in this run: each episode's final normalized performance. The paper column quotes the "
                "MAIL paper for comparison (≈: read off a plot), it is not a result of this run")
        baseline = PAPER_BEST_BASELINE.get(task)
        lines += ["", note + (f"; the paper's best baseline here: {baseline[0]} ≈{baseline[1]:.2f}." if baseline else ".")]
        for t, stage, link in plots:
            if t == task:
                lines += ["", f"![{stage}: normalized performance]({link})"]
    return lines


def _measured(s: dict[str, Any]) -> str:
    if not s.get("n"):
        return " | | | | 0"
    return f"{s['p25']:.3f} | {s['mean']:.3f} ± {s['std']:.3f} | {s['median']:.3f} | {s['p75']:.3f} | {s['n']}"


def write_report(db: StateDB, store: ArtifactStore, run_id: str) -> None:
    report = build_report(db, store, run_id)
    if report is None:
        return
    key = run_key(run_id)
    store.write_file(key, "report.json", json.dumps(report, indent=2, sort_keys=False, default=str))
    store.write_file(key, "report.md", render_markdown(report))
