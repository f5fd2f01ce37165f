"""The live view of several runs: a shared job's updates, log lines and events reach each run
that shares it, and the view shows each once."""

from __future__ import annotations

import io

from rich.console import Console

from orchestrator.bus.keys import Keys
from orchestrator.bus.messages import LogLine, Progress, RunEvent
from orchestrator.bus.session import open_session
from orchestrator.progress_view import ProgressView

from tests.service.harness import wait_for


def test_a_job_shared_by_watched_runs_has_one_bar_and_prints_each_log_line_and_event_once(orchestrator, bus, endpoint):
    keys = Keys("mail")
    out = io.StringIO()
    runs = ["r-a", "r-b"]
    worker = open_session("client", connect=[endpoint], wait_s=30)
    try:
        with ProgressView(bus.session, runs, console=Console(file=out, width=200)) as view:
            def both_subscribed() -> bool:  # a put before the subscription reached the router is lost
                for run in runs:
                    worker.put(keys.progress(run, "warm", "all"),
                               Progress(run_id=run, stage="warm", shard="all", worker_id="w", done=0).encode())
                return len(view.bars.tasks) == 2

            wait_for(both_subscribed, 15, interval=0.2, what="the view's subscriptions")
            for done in (1, 2):
                for run in runs:  # what a worker publishes for a job two live runs share
                    line = LogLine(run_id=run, stage="data", shard="00000", worker_id="w", job_id="j-1",
                                   message=f"shard line {done}", ts=100.0 + done)
                    worker.put(keys.log(run, "data"), line.encode())
                    shared = Progress(run_id=run, stage="data", shard="00000", worker_id="w", job_id="j-1",
                                      done=done, total=4, unit="episodes", ts=100.0 + done)
                    worker.put(keys.progress(run, "data", "00000"), shared.encode())
                    own = Progress(run_id=run, stage="train", shard="all", worker_id="w", job_id=f"j-{run}",
                                   done=done, total=4, unit="steps")
                    worker.put(keys.progress(run, "train", "all"), own.encode())
            for run in runs:
                worker.put(keys.event(run), RunEvent(run_id=run, type="job", stage="data", status="requeued", job_id="j-1",
                                                     message="j-1 (shard 0) worker w was lost").encode())
                worker.put(keys.event(run), RunEvent(run_id=run, type="run", status="running",
                                                     message=f"events of {run} sent").encode())
                worker.put(keys.log(run, "data"), LogLine(run_id=run, stage="data", shard="00000", worker_id="w",
                                                          message=f"last of {run}").encode())

            # each run's subscriber takes its messages in the order they were put: once its own last
            # ones are in, so is its copy of every shared one
            def trained(run: str) -> bool:
                return any(t.fields["label"] == f"{run} train" and t.completed == 2 for t in view.bars.tasks)

            def received(run: str) -> bool:
                text = out.getvalue()
                return trained(run) and f"last of {run}" in text and f"events of {run} sent" in text

            wait_for(lambda: all(received(r) for r in runs), 15, what="every update")
            bars = {t.fields["label"]: t.completed for t in view.bars.tasks if "warm" not in t.fields["label"]}
        text = out.getvalue()
    finally:
        worker.close()
    assert len(bars) == 3 and [done for label, done in bars.items() if "data[00000]" in label] == [2]
    assert text.count("shard line 1") == 1 and text.count("shard line 2") == 1 and text.count("was lost") == 1
