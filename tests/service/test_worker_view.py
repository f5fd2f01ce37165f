"""How `mail-lfd workers` describes a worker's jobs."""

from __future__ import annotations

from rich.console import Console

from orchestrator.bus.messages import WorkerInfo, WorkerJob
from orchestrator.worker_view import job_line, workers_table


def _job(**over) -> WorkerJob:
    fields = dict(job_id="j-1", kind="dmfd", attempt=1, run_id="r-1", stage="dmfd", shard="all", started=1000.0,
                  done=750, total=3000, unit="env steps")
    return WorkerJob(**{**fields, **over})


def test_a_job_line_says_where_the_job_reports_how_far_it_got_and_for_how_long():
    assert job_line(_job(), now=1125.0) == "r-1 dmfd (dmfd): 750/3000 env steps (25%), 2:05"
    shared_retry = _job(shard="00003", stage="data", kind="random_data", runs=3, attempt=2, total=None, done=12,
                        unit="episodes")
    assert job_line(shared_retry, now=1000.0 + 3 * 3600 + 7) == (
        "r-1 (+2 more runs) data[00003] (random_data, attempt 2): 12 episodes, 3:00:07")
    assert job_line(_job(done=0, total=None, unit=""), now=1001.0) == "r-1 dmfd (dmfd): no progress reported yet, 0:01"


def test_the_table_shows_busy_and_idle_workers():
    base = dict(host="h", pid=1, version="0", kinds=["dmfd"], code_versions={}, started=0.0)
    infos = [WorkerInfo(worker_id="w-busy", slots=2, jobs=[_job()], jobs_done=4, **base),
             WorkerInfo(worker_id="w-idle", slots=1, **base)]
    console = Console(width=200, record=True)
    console.print(workers_table(infos, now=1125.0))
    text = console.export_text()
    assert "2 workers on the bus" in text
    busy, idle = (next(line for line in text.splitlines() if w in line) for w in ("w-busy", "w-idle"))
    assert "1/2" in busy and "r-1 dmfd (dmfd): 750/3000" in busy and "idle" in idle and "0/1" in idle

