"""`mail-lfd run`: the orchestrator and K local worker processes in one command.

The workers are real, separate processes on a private loopback bus (a random port), exactly as
remote workers would be; only the bus endpoint and the artifact root are local.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from rich.console import Console

from orchestrator.bus.session import free_tcp_endpoint
from orchestrator.progress_view import ProgressView, stdout_console, summary_table
from orchestrator.service import Orchestrator, OrchestratorSettings
from workers.runtime import WorkerSettings, worker_main

log = logging.getLogger("mail.embedded")


def oversubscribed_stages(resolved: list, workers: int, cores: int) -> list[str]:
    """Stages whose pinned `torch_threads`, times the sweep points the local workers can run side
    by side, exceed the cores. A worker's own share of the cores only applies where a stage pins
    nothing; two dmfd jobs of two threads each on two cores thrash (57 min each, 11 alone). One
    thread is the least a job can pin, so a stage pinning 1 is never named: more jobs than cores
    is then the --workers asked for."""
    side_by_side = min(workers, len(resolved))
    if side_by_side < 2:
        return []
    names = sorted({name for r in resolved for name in r.experiment.stages})
    pinned = {name: max((getattr(r.experiment.stages.get(name), "torch_threads", None) or 0) for r in resolved)
              for name in names}
    return [name for name, threads in pinned.items() if threads > 1 and threads * side_by_side > cores]


def run_embedded(
    resolved: list,
    *,
    artifacts: str,
    workers: int | None = None,
    only: Sequence[str] = (),
    force: Sequence[str] = (),
    prefix: str = "mail",
    console: Console | None = None,
    prepare: Callable[[], None] | None = None,
) -> int:
    """Run resolved experiments to the end; 0 only when every run succeeded. `prepare` runs
    first in every worker process (tests use it to register their own stage kinds)."""
    console = console or Console(stderr=True)
    n_workers = workers or os.cpu_count() or 1
    cores = os.cpu_count() or 1
    for name in oversubscribed_stages(resolved, n_workers, cores):
        console.print(f"[yellow]warning: stages.{name}.torch_threads pins more threads than the {cores} "
                      f"cores can give {min(n_workers, len(resolved))} sweep points side by side; set "
                      f"stages.{name}.torch_threads=1 (or fewer --workers)[/yellow]")
    endpoint = free_tcp_endpoint()
    settings = OrchestratorSettings(artifacts=artifacts, listen=[endpoint], prefix=prefix, recovery_grace_s=1.0)
    ctx = mp.get_context("spawn")
    stop = threading.Event()
    interrupted = []

    def on_signal(signum, _frame):
        interrupted.append(signum)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs: list[mp.Process] = []
    try:
        with Orchestrator(settings) as orch:
            log_dir = Path(orch.store.local_root()) / "logs"
            run_ids, _ = orch.scheduler.submit(resolved, only=list(only), force=list(force))
            console.print(f"[bold]runs:[/bold] {', '.join(run_ids)}  ([dim]artifacts {orch.store.root}, "
                          f"{n_workers} worker(s), logs {log_dir}[/dim])")
            ws = WorkerSettings(connect=[endpoint], prefix=prefix, artifacts=artifacts,
                                torch_threads=max(1, cores // n_workers))
            for i in range(n_workers):
                p = ctx.Process(target=worker_main, args=(ws.model_dump_json(), prepare, str(log_dir / f"worker-{i}.log")),
                                name=f"mail-worker-{i}")
                p.start()
                procs.append(p)
            with ProgressView(orch.session, run_ids, prefix=prefix, console=console):
                while not stop.is_set():
                    statuses = [orch.scheduler.run_status(r) for r in run_ids]
                    if all(s is not None and s.status != "running" for s in statuses):
                        break
                    dead = [p for p in procs if not p.is_alive()]
                    if len(dead) == len(procs):
                        console.print("[red]every worker process exited; see the worker logs[/red]")
                        break
                    stop.wait(0.2)
            unfinished = [r for r in run_ids if orch.scheduler.run_status(r).status == "running"]
            for r in unfinished:  # nobody is left to finish them: do not leave them for a later `run`
                orch.scheduler.cancel(r)
            if interrupted:
                console.print("[yellow]interrupted: runs cancelled[/yellow]")
            statuses = [orch.scheduler.run_status(r) for r in run_ids]
            _stop_workers(procs)
            stdout_console().print(summary_table(statuses))
            for st in statuses:
                if st.error:
                    console.print(f"[red]{st.run_id}: {st.error}[/red]")
                console.print(f"report: {Path(orch.store.local_root()) / 'runs' / st.run_id / 'report.md'}")
            return 0 if all(s.status == "succeeded" for s in statuses) else 1
    finally:
        _stop_workers(procs)
        for s, h in previous.items():
            signal.signal(s, h)


def _stop_workers(procs: list[mp.Process], timeout: float = 15.0) -> None:
    for p in procs:
        if p.is_alive():
            p.terminate()
    deadline = time.monotonic() + timeout
    for p in procs:
        p.join(max(0.1, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(5)
