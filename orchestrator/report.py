"""The run directory's `report.json` and `report.md`, rewritten on every stage change so a
person (or `status`) looking at a run in progress sees where it is."""

from __future__ import annotations

import json
import time
from typing import Any

from orchestrator.store.artifacts import ArtifactStore, run_key
from orchestrator.store.state import StateDB, loads

PERF_KEY = "normalized_performance"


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
        perf_text = f"{perf['mean']:.3f} ± {perf['std']:.3f} (n={perf['n']})" if isinstance(perf, dict) and "mean" in perf else ""
        duration = f"{s['duration_s']:.1f}" if s["duration_s"] is not None else ""
        lines.append(f"| {name} | {s['kind']} | {s['status']} | {'yes' if s['cached'] else 'no'} | {duration} | {perf_text} |")
    figures = [(name, f) for name, s in report["stages"].items() for f in s["files"] if f.endswith(".png")]
    if figures:
        lines += ["", "## Figures", ""]
        for name, f in figures:
            lines.append(f"![{name}: {f}](../../{report['stages'][name]['artifact']}/{f})")
    lines += ["", "Stage outputs are under `stages/` of the artifact root; `report.json` has every metric."]
    return "\n".join(lines) + "\n"


def write_report(db: StateDB, store: ArtifactStore, run_id: str) -> None:
    report = build_report(db, store, run_id)
    if report is None:
        return
    key = run_key(run_id)
    store.write_file(key, "report.json", json.dumps(report, indent=2, sort_keys=False, default=str))
    store.write_file(key, "report.md", render_markdown(report))
