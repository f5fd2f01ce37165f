"""`mail-lfd report RUN [RUN ...]`: several runs side by side.

One table (per task) of the normalized performance statistics of every run's datasets
(teacher_demos, random_data, demo1p, convert = D_student) and policies (the evaluate stage's
policy row, the dmfd stage's final validation), with the config values that differ between the
compared runs as columns and the paper's numbers beside ours where the paper has them; the dmfd
learning curves overlaid; box plots of the per-episode values. Written as `comparison.md`,
`comparison.json` and PNGs into one directory.

Everything comes from the runs' directories (`report.json`, `config.yaml`) and the stage outputs
they name (`episodes.json`, `conversions.json`, `evaluation.json`); a sweep id is expanded with the
orchestrator's SQLite state (or, without one, the `sweep_id` the runs' reports carry).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

from orchestrator.report import DATASET_KINDS, PAPER, PAPER_BEST_BASELINE, PERF_KEY, ROW_ORDER
from orchestrator.store.artifacts import ArtifactError, ArtifactStore, directory_problem, run_key

COMPARISON_MD = "comparison.md"
COMPARISON_JSON = "comparison.json"
STATS = ("p25", "mean", "std", "median", "p75", "n")
#: Comparison rows in table order: the evaluated policy, dmfd's final validation, then the datasets.
COMPARE_ORDER = ("policy", "validation") + tuple(r for r in ROW_ORDER if r != "policy")
ROW_LABELS = {"policy": "MAIL policy", "validation": "DMfD final validation", "student": "D_student",
              "demo1p": "D_demo1p", "teacher": "D_teacher", "random": "D_random"}
#: Where a stage output keeps every episode's final normalized performance (as the stages write them).
EPISODES_JSON = "episodes.json"
CONVERSIONS_JSON = "conversions.json"
EVALUATION_JSON = "evaluation.json"


class CompareError(ValueError):
    """A run or sweep id that does not exist, or runs that cannot be compared: the user's mistake."""


@dataclass
class Run:
    index: int
    run_id: str
    report: dict[str, Any]
    config: dict[str, Any]  # flattened resolved config (dotted keys)
    label: str = ""


@dataclass
class Comparison:
    runs: list[Run]
    differing: list[str]
    rows: list[dict[str, Any]]
    curves: dict[str, dict[str, list[dict[str, float]]]]  # task -> run label -> learning curve
    episodes: dict[int, list[float]] = field(default_factory=dict)  # row index -> every episode's value
    notes: list[str] = field(default_factory=list)
    figures: dict[str, list[str]] = field(default_factory=dict)  # task -> PNG file names


# ------------------------------------------------------------------------------------------ ids


def _state_db_path(store: ArtifactStore) -> Path | None:
    path = Path(store.local_root()) / "state" / "orchestrator.sqlite"
    return path if path.is_file() else None


def _known_runs(store: ArtifactStore) -> list[str]:
    runs_dir = Path(store.local_root()) / "runs"
    if not runs_dir.is_dir():
        return []
    return sorted(p.name for p in runs_dir.iterdir() if (p / "report.json").is_file())


def _sweeps(store: ArtifactStore, db_path: Path | None) -> dict[str, list[str]]:
    """Every sweep id with its run ids in submission order: from SQLite when there is a state
    database, else from the runs' report.json files."""
    sweeps: dict[str, list[str]] = {}
    if db_path is not None:
        from orchestrator.store.state import StateDB

        db = StateDB(db_path)
        try:
            for row in db.query("SELECT run_id, sweep_id FROM runs WHERE sweep_id IS NOT NULL ORDER BY created, run_id"):
                sweeps.setdefault(row["sweep_id"], []).append(row["run_id"])
        finally:
            db.close()
        return sweeps
    reports = []
    for run_id in _known_runs(store):
        report = _read_json(store, run_key(run_id), "report.json")
        if report and report.get("sweep_id"):
            reports.append((report.get("created") or 0, run_id, report["sweep_id"]))
    for _, run_id, sweep_id in sorted(reports):
        sweeps.setdefault(sweep_id, []).append(run_id)
    return sweeps


def expand_ids(store: ArtifactStore, ids: list[str]) -> list[str]:
    """Run ids and sweep ids -> run ids (a sweep's in submission order, each run once). Raises
    CompareError naming the unknown id and what exists."""
    db_path = _state_db_path(store)
    sweeps: dict[str, list[str]] | None = None
    out: list[str] = []
    for ident in ids:
        try:
            key = run_key(ident)
        except ArtifactError:
            raise CompareError(f"{ident!r} is not a run or sweep id") from None
        if store.read_file(key, "report.json") is not None:
            found = [ident]
        else:
            sweeps = _sweeps(store, db_path) if sweeps is None else sweeps
            if ident not in sweeps:
                runs = _known_runs(store)
                shown = ", ".join(runs[:10]) + (f", ... ({len(runs)} in all)" if len(runs) > 10 else "")
                raise CompareError(
                    f"no report for run {ident} (and no sweep of that id) under {store.root}: "
                    + (f"runs there: {shown}" if runs else "there are no runs there")
                    + (f"; sweeps: {', '.join(sweeps)}" if sweeps else "; no sweeps"))
            found = sweeps[ident]
        out += [r for r in found if r not in out]
    return out


# --------------------------------------------------------------------------------------- config


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts -> dotted keys; lists and scalars are leaves."""
    if isinstance(value, dict) and value:
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: value} if prefix else {}


_MISSING = object()


def differing_keys(configs: list[dict[str, Any]]) -> list[str]:
    """The dotted keys whose value is not the same in every config (absent counts as a value)."""
    keys = dict.fromkeys(k for c in configs for k in c)
    return [k for k in keys
            if len({json.dumps(c[k], sort_keys=True, default=str) if k in c else "<absent>" for c in configs}) > 1]


def _config_text(value: Any) -> str:
    if value is _MISSING:
        return "—"
    if isinstance(value, (dict, list)):
        return json.dumps(value, default=str)
    return str(value)


# ------------------------------------------------------------------------------------------ build


def _read_json(store: ArtifactStore, key: str, name: str) -> Any:
    try:
        data = store.read_file(key, name)
    except ArtifactError:
        return None
    if data is None:
        return None
    try:
        return json.loads(data)
    except json.JSONDecodeError:
        return None


def load_runs(store: ArtifactStore, run_ids: list[str]) -> list[Run]:
    runs = []
    for i, run_id in enumerate(run_ids, 1):
        report = _read_json(store, run_key(run_id), "report.json")
        if report is None:
            raise CompareError(f"run {run_id!r} has no readable report.json under {store.root}")
        text = store.read_file(run_key(run_id), "config.yaml")
        config = flatten(yaml.safe_load(text) or {}) if text else {}
        runs.append(Run(i, run_id, report, config))
    return runs


def _summary(perf: Any) -> dict[str, Any] | None:
    if not isinstance(perf, dict) or "mean" not in perf:
        return None
    return {k: perf.get(k) for k in STATS}


def _episodes(store: ArtifactStore, stage: dict[str, Any], row: str) -> list[float] | None:
    """Every episode's final normalized performance of a stage's output, where the stage wrote it."""
    artifact = stage.get("artifact")
    if not artifact:
        return None
    kind = stage["kind"]
    if kind in ("teacher_demos", "random_data", "demo1p"):
        data = _read_json(store, artifact, EPISODES_JSON)
        values = data.get("final_normalized_performance") if isinstance(data, dict) else None
    elif kind == "convert":
        data = _read_json(store, artifact, CONVERSIONS_JSON)
        values = [r["final_normalized"] for r in data if r.get("kept")] if isinstance(data, list) else None
    elif kind == "evaluate" and row == "policy":
        data = _read_json(store, artifact, EVALUATION_JSON)
        values = [r["final"] for r in data.get("rollouts", [])] if isinstance(data, dict) else None
    else:
        values = None
    return [float(v) for v in values] if values else None


def _task(run: Run, metrics: dict[str, Any]) -> str:
    return metrics.get("task") or run.config.get("env.task") or "unknown task"


def _run_label(run: Run, differing: list[str]) -> str:
    shown = [k for k in differing if k not in ("name", "env.task")][:2]
    if shown:
        text = ", ".join(f"{k.rsplit('.', 1)[-1]}={_config_text(run.config.get(k, _MISSING))}" for k in shown)
        return f"#{run.index} {text}"[:48]
    return f"#{run.index} {run.run_id}"


def build_comparison(store: ArtifactStore, run_ids: list[str]) -> Comparison:
    runs = load_runs(store, run_ids)
    differing = differing_keys([r.config for r in runs]) if len(runs) > 1 else []
    for r in runs:
        r.label = _run_label(r, differing)
    rows: list[dict[str, Any]] = []
    episodes: dict[int, list[float]] = {}
    curves: dict[str, dict[str, list[dict[str, float]]]] = {}
    notes: list[str] = []

    def add(run: Run, stage_name: str, stage: dict[str, Any], row: str, task: str, summary: dict[str, Any],
            values: list[float] | None) -> None:
        paper = PAPER.get((task, row))
        rows.append({
            "task": task, "run": run.index, "run_id": run.run_id, "run_label": run.label,
            "run_status": run.report.get("status"), "row": row,
            "label": ROW_LABELS.get(row, f"D_{row}"), "stage": stage_name, "kind": stage["kind"],
            "artifact": stage.get("artifact"), PERF_KEY: summary,
            "paper": None if paper is None else {"mean": paper.mean, "std": paper.std, "p25": paper.p25,
                                                  "median": paper.median, "p75": paper.p75,
                                                  "approximate": paper.approximate, "text": paper.text()},
            "config": {k: run.config[k] for k in differing if k in run.config},
            "episodes_available": values is not None,
        })
        if values is not None:
            episodes[len(rows) - 1] = values

    for run in runs:
        stages = run.report.get("stages", {})
        done = {n: s for n, s in stages.items() if s.get("status") == "succeeded"}
        if not done:
            notes.append(f"run #{run.index} `{run.run_id}` ({run.report.get('status')}) has no finished stage")
        dataset_dirs = {PurePosixPath(s["artifact"]).name for s in done.values()
                        if s["kind"] in DATASET_KINDS and s.get("artifact")}
        for name, s in done.items():
            m = s.get("metrics") or {}
            task = _task(run, m)
            if s["kind"] in DATASET_KINDS and _summary(m.get(PERF_KEY)):
                row = DATASET_KINDS[s["kind"]]
                add(run, name, s, row, task, _summary(m[PERF_KEY]), _episodes(store, s, row))
            elif s["kind"] == "dmfd" and _summary(m.get(PERF_KEY)):
                add(run, name, s, "validation", task, _summary(m[PERF_KEY]), None)
                curve = [p for p in m.get("learning_curve") or [] if "env_steps" in p and PERF_KEY in p]
                if curve:
                    curves.setdefault(task, {})[run.label] = curve
            elif s["kind"] == "evaluate":
                evaluation = _read_json(store, s["artifact"], EVALUATION_JSON) if s.get("artifact") else None
                values_by_label = evaluation.get("values", {}) if isinstance(evaluation, dict) else {}
                for r in m.get("rows", []):
                    summary = _summary(r.get(PERF_KEY))
                    if summary is None:
                        continue
                    if r["row"] == "policy":
                        add(run, name, s, "policy", task, summary, _episodes(store, s, "policy"))
                    elif r.get("input") not in dataset_dirs:  # a dataset no stage of this run made
                        v = values_by_label.get(r.get("label"))
                        add(run, name, s, r["row"], task, summary, [float(x) for x in v] if v else None)
    order = {r: i for i, r in enumerate(COMPARE_ORDER)}
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    indexed = sorted(range(len(rows)), key=lambda i: (tasks.index(rows[i]["task"]),
                                                      order.get(rows[i]["row"], len(order)), rows[i]["run"], i))
    rows_sorted = [rows[i] for i in indexed]
    episodes_sorted = {new: episodes[old] for new, old in enumerate(indexed) if old in episodes}
    for r, i in zip(rows_sorted, range(len(rows_sorted))):
        r["index"] = i
    return Comparison(runs, differing, rows_sorted, curves, episodes_sorted, notes)


# ----------------------------------------------------------------------------------------- write


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "task"


def default_name(ids: list[str], run_ids: list[str]) -> str:
    """The output directory's name: the one id given, else a digest of the run ids."""
    if len(ids) == 1:
        return _slug(ids[0])
    return "compare-" + hashlib.sha1("\n".join(run_ids).encode()).hexdigest()[:10]


def plot_comparison(comp: Comparison, out: Path) -> None:
    from workers.plots import box_plot, learning_curve, performance_bars

    for task in dict.fromkeys(r["task"] for r in comp.rows):
        rows = [r for r in comp.rows if r["task"] == task]
        files: list[str] = []
        slug = _slug(task)
        name = f"performance_{slug}.png"
        performance_bars(
            [(f"{r['label']}\n{r['run_label']}", r[PERF_KEY]["mean"], r[PERF_KEY]["std"],
              r["paper"]["mean"] if r["paper"] else None) for r in rows],
            out / name, title=f"{task}: normalized performance, mean ± std (◆ paper)")
        files.append(name)
        groups, refs = {}, {}
        for r in rows:
            key = f"{r['label']}\n{r['run_label']}"
            if r["index"] in comp.episodes:
                groups[key] = comp.episodes[r["index"]]
                refs[key] = r["paper"]["mean"] if r["paper"] else None
            else:
                comp.notes.append(f"{task}: no per-episode values for {r['label']} of run #{r['run']} "
                                  f"(`{r['stage']}`), left out of the box plot")
        if groups:
            name = f"box_{slug}.png"
            box_plot(groups, out / name, title=f"{task}: final normalized performance per episode",
                     references=refs)
            files.append(name)
        if comp.curves.get(task):
            name = f"learning_curves_{slug}.png"
            learning_curve(
                {label: ([p["env_steps"] for p in c], [p[PERF_KEY] for p in c]) for label, c in comp.curves[task].items()},
                out / name, title=f"{task}: dmfd validation (deterministic policy)",
                reference=PAPER[(task, "policy")].mean if (task, "policy") in PAPER else None)
            files.append(name)
        elif any(r["row"] in ("validation", "policy") for r in rows):
            comp.notes.append(f"{task}: no dmfd learning curve in these runs")
        comp.figures[task] = files


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return f"{v:.3f}"


def render_comparison(comp: Comparison) -> str:
    lines = [f"# Comparison of {len(comp.runs)} run(s)", "",
             "| # | run | experiment | status | sweep | " + " | ".join(f"`{k}`" for k in comp.differing) + (" |" if comp.differing else "|"),
             "| --- " * (5 + len(comp.differing)) + "|"]
    for run in comp.runs:
        cells = [str(run.index), f"`{run.run_id}`", str(run.report.get("name", "")), str(run.report.get("status", "")),
                 f"`{run.report['sweep_id']}`" if run.report.get("sweep_id") else ""]
        cells += [_config_text(run.config.get(k, _MISSING)) for k in comp.differing]
        lines.append("| " + " | ".join(cells) + " |")
    if comp.differing:
        lines += ["", f"Columns after *sweep*: the config keys whose values differ between these runs "
                      f"({len(comp.differing)}; the runs' resolved config.yaml, flattened)."]
    elif len(comp.runs) > 1:
        lines += ["", "The runs' resolved configs are identical."]
    config_head = "".join(f" `{k}` |" for k in comp.differing)
    for task in dict.fromkeys(r["task"] for r in comp.rows):
        lines += ["", f"## Normalized performance ({task})", "",
                  "| # | run | row | stage |" + config_head
                  + " 25th pct | mean ± std | median | 75th pct | n | paper (25th / mean ± std / median / 75th) |",
                  "| --- " * (4 + len(comp.differing) + 6) + "|"]
        for r in (r for r in comp.rows if r["task"] == task):
            s = r[PERF_KEY]
            mean = f"{_fmt(s['mean'])} ± {_fmt(s['std'])}" if _fmt(s["mean"]) else ""
            cells = [str(r["run"]), f"`{r['run_id']}`", r["label"], f"`{r['stage']}`"]
            cells += [_config_text(r["config"].get(k, _MISSING)) for k in comp.differing]
            cells += [_fmt(s["p25"]), mean, _fmt(s["median"]), _fmt(s["p75"]), str(s["n"] or 0),
                      r["paper"]["text"] if r["paper"] else "—"]
            lines.append("| " + " | ".join(cells) + " |")
        baseline = PAPER_BEST_BASELINE.get(task)
        lines += ["", "Each row: the final normalized performance of every episode of that dataset or policy in that "
                      "run. *DMfD final validation* is the dmfd stage's kept policy on its held-out validation variants; "
                      "*MAIL policy* the evaluate stage's rollouts. The paper column quotes the MAIL paper (≈: read off "
                      "a plot); it is not a result of these runs"
                  + (f"; the paper's best baseline here: {baseline[0]} ≈{baseline[1]:.2f}." if baseline else ".")]
        for f in comp.figures.get(task, []):
            lines += ["", f"![{task}: {f}]({f})"]
    if not comp.rows:
        lines += ["", "No finished stage of these runs has normalized performance statistics."]
    if comp.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in comp.notes]
    return "\n".join(lines) + "\n"


def comparison_json(comp: Comparison) -> dict[str, Any]:
    return {
        "runs": [{"index": r.index, "run_id": r.run_id, "label": r.label, "name": r.report.get("name"),
                  "status": r.report.get("status"), "sweep_id": r.report.get("sweep_id"),
                  "sweep_point": r.report.get("sweep_point", {}),
                  "config": {k: r.config[k] for k in comp.differing if k in r.config}} for r in comp.runs],
        "differing_config_keys": comp.differing,
        "rows": comp.rows,
        "episodes": {str(i): v for i, v in comp.episodes.items()},
        "learning_curves": comp.curves,
        "figures": comp.figures,
        "notes": comp.notes,
    }


def _jsonable(value: Any) -> Any:
    """NaN (a summary of no episodes) as null: comparison.json is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def write_comparison(store: ArtifactStore, ids: list[str], out: str | Path | None = None) -> tuple[Path, Comparison]:
    """Expand `ids`, compare the runs, write comparison.md/.json and the PNGs to `out` (default
    ARTIFACTS/reports/<name>/). Returns the directory and the comparison."""
    if not ids:
        raise CompareError("give at least one run or sweep id")
    run_ids = expand_ids(store, ids)
    comp = build_comparison(store, run_ids)
    directory = Path(out) if out else Path(store.local_root()) / "reports" / default_name(ids, run_ids)
    problem = directory_problem(directory)
    if problem:
        raise CompareError(f"the comparison's directory: {problem}")
    plot_comparison(comp, directory)
    (directory / COMPARISON_JSON).write_text(json.dumps(_jsonable(comparison_json(comp)), indent=2, default=str,
                                                        allow_nan=False))
    (directory / COMPARISON_MD).write_text(render_comparison(comp))
    return directory, comp
