"""Live progress of runs from the bus: rich bars per stage and shard, events and log lines
printed above them, and the summary table at the end. The same view serves `run` (embedded)
and `watch` (any orchestrator on the bus)."""

from __future__ import annotations

import sys
import threading
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from orchestrator.bus.keys import Keys
from orchestrator.bus.messages import BadMessage, LogLine, Progress as ProgressMsg, RunEvent, RunStatus
from workers.stats import summary_text

PERF_KEY = "normalized_performance"
#: Shared jobs' messages remembered to print each once: far more than arrive between two copies.
SEEN_MESSAGES = 1024


class ProgressView:
    def __init__(self, session: Any, run_ids: list[str], prefix: str = "mail", console: Console | None = None):
        self.session = session
        self.keys = Keys(prefix)
        self.run_ids = run_ids
        self.console = console or Console(stderr=True)
        self.bars = Progress(
            TextColumn("[bold]{task.fields[label]}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[unit]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[extra]}"),
            console=self.console,
            transient=False,
        )
        #: One bar per job (its updates reach every watched run that shares it), else per shard
        self._tasks: dict[tuple[str, ...], int] = {}
        #: Shared jobs' log lines and events already printed (each arrives once per watched run sharing it)
        self._seen: dict[tuple, None] = {}
        self._lock = threading.Lock()
        self._subs: list[Any] = []
        self.many = len(run_ids) > 1

    def __enter__(self) -> ProgressView:
        self.bars.start()
        for r in self.run_ids:
            self._subs += [
                self.session.declare_subscriber(self.keys.progress_of_run(r), self._on_progress),
                self.session.declare_subscriber(self.keys.event(r), self._on_event),
                self.session.declare_subscriber(f"{self.keys.prefix}/run/{r}/log/*", self._on_log),
            ]
        return self

    def __exit__(self, *exc: Any) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs = []
        self.bars.stop()

    def _label(self, run_id: str, stage: str, shard: str) -> str:
        head = f"{run_id} " if self.many else ""
        return f"{head}{stage}" + ("" if shard == "all" else f"[{shard}]")

    def _on_progress(self, sample) -> None:
        try:
            p = ProgressMsg.decode(sample.payload.to_bytes())
        except BadMessage:
            return
        key = (p.job_id,) if p.job_id else (p.run_id, p.stage, p.shard)
        extra = " ".join(f"{k}={v:.3g}" for k, v in list(p.metrics.items())[:4])
        with self._lock:
            if key not in self._tasks:
                label = self._label(p.run_id, p.stage, p.shard)
                self._tasks[key] = self.bars.add_task("", total=p.total, label=label, unit=p.unit, extra=extra)
            self.bars.update(self._tasks[key], completed=p.done, total=p.total, unit=p.unit, extra=extra)

    def _on_event(self, sample) -> None:
        try:
            ev = RunEvent.decode(sample.payload.to_bytes())
        except BadMessage:
            return
        if ev.type == "job" and (ev.status in ("leased", "succeeded")
                                 or not self._first_copy((ev.job_id or "", ev.status, ev.message))):
            return
        what = ev.stage or "run"
        cached = " (cached)" if ev.cached and ev.status == "succeeded" else ""
        color = {"succeeded": "green", "failed": "red", "cancelled": "yellow", "requeued": "yellow"}.get(ev.status, "cyan")
        head = f"{ev.run_id} " if self.many or ev.type == "run" else ""
        message = f": {ev.message}" if ev.message else ""
        self.console.log(f"{head}[bold]{what}[/bold] [{color}]{ev.status}[/{color}]{cached}{message}")

    def _first_copy(self, key: tuple) -> bool:
        """Whether this is the first copy seen of a message that every watched run sharing a job
        gets (a log line, a job event)."""
        with self._lock:
            if key in self._seen:
                return False
            self._seen[key] = None
            if len(self._seen) > SEEN_MESSAGES:
                del self._seen[next(iter(self._seen))]
            return True

    def _on_log(self, sample) -> None:
        try:
            line = LogLine.decode(sample.payload.to_bytes())
        except BadMessage:
            return
        if line.job_id and not self._first_copy((line.job_id, line.ts, line.message)):
            return
        self.console.log(f"[dim]{line.stage}[{line.shard}] {line.level}: {line.message}[/dim]")


def summary_table(statuses: list[RunStatus]) -> Table:
    many = len(statuses) > 1
    title = "MAIL run summary" + ("" if many or not statuses else f": {statuses[0].run_id} ({statuses[0].status})")
    table = Table(title=title)
    for col in (["run"] if many else []) + ["stage", "kind", "status", "cached", "time (s)", "normalized performance", "metrics"]:
        table.add_column(col, overflow="fold")
    for st in statuses:
        for s in st.stages:
            perf = s.metrics.get(PERF_KEY)
            perf_text = summary_text(perf)
            others = ", ".join(f"{k}={_short(v)}" for k, v in s.metrics.items() if k != PERF_KEY and not isinstance(v, (dict, list)))
            color = {"succeeded": "green", "failed": "red", "cancelled": "yellow"}.get(s.status, "white")
            table.add_row(*([st.run_id] if many else []), s.name, s.kind, f"[{color}]{s.status}[/{color}]",
                          "yes" if s.cached else "no", f"{s.duration_s:.1f}" if s.duration_s is not None else "",
                          perf_text, others[:100])
    return table


def stdout_console() -> Console:
    """Tables go to stdout, wide enough to stay readable when stdout is a file or a pipe."""
    return Console() if sys.stdout.isatty() else Console(width=160)


def _short(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)
