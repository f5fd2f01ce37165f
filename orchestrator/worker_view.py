"""`mail-lfd workers`: the workers on the bus and what each runs now, once or refreshed live."""

from __future__ import annotations

import contextlib
import functools
import threading
import time

from rich.console import Console
from rich.live import Live
from rich.table import Table

from orchestrator.bus.messages import WorkerInfo, WorkerJob
from orchestrator.client import Client


def workers_table(infos: list[WorkerInfo], now: float | None = None) -> Table:
    now = time.time() if now is None else now
    table = Table(title=f"{len(infos)} worker{'' if len(infos) == 1 else 's'} on the bus")
    for col in ("worker", "host", "pid", "up", "slots", "finished", "running"):
        table.add_column(col, overflow="fold")
    for w in infos:
        running = "\n".join(job_line(j, now) for j in w.jobs) or "[dim]idle[/dim]"
        table.add_row(w.worker_id, w.host, str(w.pid), duration(now - w.started), f"{len(w.jobs)}/{w.slots}",
                      str(w.jobs_done), running)
    return table


def job_line(job: WorkerJob, now: float) -> str:
    shard = "" if job.shard == "all" else f"[{job.shard}]"
    shared = f" (+{job.runs - 1} more run{'s' if job.runs > 2 else ''})" if job.runs > 1 else ""
    if job.total:
        progress = f"{job.done:.0f}/{job.total:.0f} {job.unit} ({100 * job.done / job.total:.0f}%)"
    elif job.unit or job.done:
        progress = f"{job.done:.0f} {job.unit}".strip()
    else:
        progress = "no progress reported yet"
    retry = f", attempt {job.attempt}" if job.attempt > 1 else ""
    return f"{job.run_id}{shared} {job.stage}{shard} ({job.kind}{retry}): {progress}, {duration(now - job.started)}"


def duration(seconds: float) -> str:
    seconds = max(0, int(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def watch_workers(client: Client, console: Console, interval_s: float, stop: threading.Event) -> None:
    """Refresh the table every ``interval_s`` until ``stop`` is set (Ctrl-C in the command); on
    something that is not a terminal (a pipe, a file) each refresh is printed below the last."""
    with contextlib.ExitStack() as stack:
        if console.is_terminal:
            live = stack.enter_context(Live(console=console, auto_refresh=False))
            show = functools.partial(live.update, refresh=True)
        else:
            show = console.print
        show(workers_table(client.workers()))
        while not stop.wait(interval_s):
            show(workers_table(client.workers()))
