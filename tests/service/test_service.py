"""The service for real: an orchestrator, spawned worker processes and a client on a loopback
zenoh bus, SQLite state, and artifacts on disk."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest
import zenoh
from rich.console import Console

from orchestrator.bus.keys import Keys
from orchestrator.bus.messages import Ack, LeaseReply, LeaseRequest, LogLine, Progress, SubmitReply, WorkerInfo
from orchestrator.bus.session import free_tcp_endpoint, open_session
from orchestrator.cli import main
from orchestrator.client import Client
from orchestrator.service import Orchestrator
from orchestrator.store.state import StateError
from orchestrator.worker_view import watch_workers
from workers.runtime import Worker, WorkerSettings
from workers.stages import registry

from tests.service.harness import Bus, db_rows, orchestrator_settings, spawn_orchestrator, stop_process, wait_for

SQUARES_8 = sum(i * i for i in range(8))


def write_experiment(tmp_path, body: str, name: str = "exp.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return str(path)


def two_stage(tmp_path, seconds_per_item: float = 0.0, items: int = 8, per_shard: int = 2) -> str:
    return write_experiment(tmp_path, f"""
        name: svc
        stages:
          count: {{kind: svctest_count, items: {items}, per_shard: {per_shard}, seconds_per_item: {seconds_per_item}}}
          total: {{kind: svctest_total}}
        """)


def waiting_experiment(tmp_path, seconds: float) -> str:
    """One stage that waits ``seconds`` (reporting progress), unless it is cancelled first."""
    return write_experiment(tmp_path, f"""
        name: waiting
        stages:
          wait: {{kind: svctest_wait, max_seconds: {seconds}}}
        """, "wait.yaml")


def report(artifacts, run_id):
    return json.loads((artifacts / "runs" / run_id / "report.json").read_text())


def _lease_as_probe(bus, kind: str):
    """Lease a job under a liveliness token of a worker that is not running: the caller decides
    what happens before a `Worker` runs it."""
    keys = Keys("mail")
    request = LeaseRequest(worker_id="probe", slot=0, kinds=[kind], code_versions={kind: registry.code_version(kind)})
    token = bus.session.liveliness().declare_token(keys.worker("probe"))

    def lease():
        reply = next(iter(bus.session.get(keys.lease, payload=request.encode(), timeout=5)))
        return LeaseReply.decode(reply.ok.payload.to_bytes()).job

    return wait_for(lease, what="the lease"), token


def _run_as_probe(bus, job, within_s: float = 20) -> None:
    worker = Worker(WorkerSettings(connect=[bus.endpoint], worker_id="probe", kinds=[job.kind], result_deadline_s=5))
    worker._session = bus.session
    running = threading.Thread(target=worker._execute, args=(job,), daemon=True)
    running.start()
    running.join(within_s)
    assert not running.is_alive(), "the job ran on"


def test_sharded_run_on_two_workers_completes_and_merges(tmp_path, orchestrator, bus):
    bus.worker()
    bus.worker()

    def two_infos():
        replies = bus.session.get("mail/worker/*/info", target=zenoh.QueryTarget.ALL, timeout=2)
        infos = [WorkerInfo.decode(r.ok.payload.to_bytes()) for r in replies if r.ok]
        return infos if len(infos) == 2 else None

    infos = wait_for(two_infos, 30, what="both workers' info")
    assert all("svctest_count" in i.kinds and i.slots == 1 and i.pid > 0 for i in infos)
    logs: list[LogLine] = []
    sub = bus.session.declare_subscriber("mail/run/*/log/*", lambda s: logs.append(LogLine.decode(s.payload.to_bytes())))
    reply = bus.client.submit(two_stage(tmp_path, seconds_per_item=0.1))
    assert reply.ok, reply.error
    (run_id,) = reply.run_ids
    status = bus.client.wait([run_id], timeout_s=60)[run_id]
    sub.undeclare()
    assert status.status == "succeeded"
    assert any(line.stage == "total" and f"total is {SQUARES_8}" in line.message for line in logs)
    rep = report(bus.artifacts, run_id)
    assert rep["status"] == "succeeded"
    assert rep["stages"]["count"]["metrics"] == {"n": 8, "sum": SQUARES_8}
    assert rep["stages"]["total"]["metrics"]["total"] == SQUARES_8
    assert all(not s["cached"] for s in rep["stages"].values())
    # the four shards ran on both workers, each published atomically, then merged
    workers = {w for (w,) in db_rows(bus.artifacts, "SELECT DISTINCT worker_id FROM attempts")}
    assert len(workers) == 2
    count_dir = bus.artifacts / rep["stages"]["count"]["artifact"]
    assert json.loads((count_dir / "values.json").read_text()) == [i * i for i in range(8)]
    assert (count_dir / "_COMPLETE.json").is_file()
    wait_for(lambda: not count_dir.with_name(count_dir.name + ".shards").exists(), 10, what="merged shards removed")
    assert (bus.artifacts / "runs" / run_id / "config.yaml").read_text().startswith("name: svc") or \
        "svctest_count" in (bus.artifacts / "runs" / run_id / "config.yaml").read_text()
    assert "| count | svctest_count | succeeded |" in (bus.artifacts / "runs" / run_id / "report.md").read_text()


def test_second_run_is_cached_and_force_recomputes(tmp_path, orchestrator, bus):
    bus.worker()
    path = two_stage(tmp_path)
    first = bus.client.submit(path).run_ids[0]
    assert bus.client.wait([first], timeout_s=60)[first].status == "succeeded"
    jobs_before = db_rows(bus.artifacts, "SELECT COUNT(*) FROM jobs")[0][0]

    second = bus.client.submit(path).run_ids[0]
    assert bus.client.wait([second], timeout_s=60)[second].status == "succeeded"
    rep = report(bus.artifacts, second)
    assert rep["stages"]["count"]["cached"] and rep["stages"]["total"]["cached"]
    assert rep["stages"]["total"]["metrics"]["total"] == SQUARES_8
    assert db_rows(bus.artifacts, "SELECT COUNT(*) FROM jobs")[0][0] == jobs_before

    third = bus.client.submit(path, force=["total"]).run_ids[0]
    assert bus.client.wait([third], timeout_s=60)[third].status == "succeeded"
    rep = report(bus.artifacts, third)
    assert rep["stages"]["count"]["cached"] and not rep["stages"]["total"]["cached"]
    assert db_rows(bus.artifacts, "SELECT COUNT(*) FROM jobs")[0][0] == jobs_before + 1


def test_sweep_shares_stages_with_the_same_fingerprint(tmp_path, orchestrator, bus):
    bus.worker()
    reply = bus.client.submit(two_stage(tmp_path, seconds_per_item=0.05), sweeps=["stages.total.scale=1,2,3"])
    assert reply.ok and len(reply.run_ids) == 3 and reply.sweep_id
    statuses = bus.client.wait(reply.run_ids, timeout_s=60)
    assert all(s.status == "succeeded" for s in statuses.values())
    totals = sorted(report(bus.artifacts, r)["stages"]["total"]["metrics"]["total"] for r in reply.run_ids)
    assert totals == [SQUARES_8, 2 * SQUARES_8, 3 * SQUARES_8]
    kinds = dict(db_rows(bus.artifacts, "SELECT kind, COUNT(*) FROM computations GROUP BY kind"))
    assert kinds == {"svctest_count": 1, "svctest_total": 3}


def test_worker_killed_mid_job_is_replaced_and_the_run_completes(tmp_path, orchestrator, bus):
    first = bus.worker()
    reply = bus.client.submit(two_stage(tmp_path, seconds_per_item=0.4, items=4, per_shard=4))
    run_id = reply.run_ids[0]
    seen: list[Progress] = []
    sub = bus.session.declare_subscriber(f"mail/run/{run_id}/progress/**",
                                         lambda s: seen.append(Progress.decode(s.payload.to_bytes())))
    try:
        wait_for(lambda: any(p.stage == "count" and p.done >= 1 for p in seen), 30, what="first progress")
    finally:
        sub.undeclare()
    victim = {p.worker_id for p in seen}.pop()
    assert str(first.pid) in victim
    os.kill(first.pid, signal.SIGKILL)
    bus.worker()
    assert bus.client.wait([run_id], timeout_s=60)[run_id].status == "succeeded"
    attempts = db_rows(bus.artifacts, "SELECT attempt, worker_id, status FROM attempts ORDER BY started")
    assert attempts[0][1] == victim and attempts[0][2] == "lost"
    assert any(a[0] == 2 and a[1] != victim and a[2] == "succeeded" for a in attempts)
    assert report(bus.artifacts, run_id)["stages"]["total"]["metrics"]["total"] == sum(i * i for i in range(4))


def test_failing_stage_fails_the_run_with_the_workers_message(tmp_path, orchestrator, bus):
    bus.worker()
    path = write_experiment(tmp_path, """
        name: failing
        stages:
          boom: {kind: svctest_boom, message: "the sensor exploded"}
        """)
    run_id = bus.client.submit(path).run_ids[0]
    status = bus.client.wait([run_id], timeout_s=30)[run_id]
    assert status.status == "failed"
    assert "the sensor exploded" in status.error and "ValueError" in status.error
    rep = report(bus.artifacts, run_id)
    assert rep["stages"]["boom"]["status"] == "failed"
    assert "Traceback" in rep["stages"]["boom"]["error"]


def test_cancel_stops_the_job_and_frees_the_worker(tmp_path, orchestrator, bus):
    bus.worker()
    waiting = waiting_experiment(tmp_path, 60)
    run_id = bus.client.submit(waiting).run_ids[0]
    wait_for(lambda: any(a[0] == "running" for a in db_rows(bus.artifacts, "SELECT status FROM attempts")), 30,
             what="the job to start")
    ack = bus.client.cancel(run_id)
    assert ack.ok
    assert bus.client.status(run_id).status == "cancelled"
    wait_for(lambda: db_rows(bus.artifacts, "SELECT status FROM attempts")[0][0] == "cancelled", 15,
             what="the worker to report the cancellation")
    assert not bus.client.cancel(run_id).ok  # already cancelled
    other = bus.client.submit(two_stage(tmp_path)).run_ids[0]
    assert bus.client.wait([other], timeout_s=30)[other].status == "succeeded"


def test_a_cancel_between_a_lease_and_the_workers_subscription_still_stops_the_job(tmp_path, orchestrator, bus):
    """A worker hears of a cancellation on its run's event key, which it subscribes to only once
    it holds the job: an event published in between reaches nobody. Here the whole gap is
    forced: the job is leased, the run cancelled, and only then does a worker run the job."""
    waiting = waiting_experiment(tmp_path, 60)
    run_id = bus.client.submit(waiting).run_ids[0]
    job, token = _lease_as_probe(bus, "svctest_wait")
    try:
        assert bus.client.cancel(run_id).ok  # its event goes out before anyone subscribes to the run
        _run_as_probe(bus, job)
        assert db_rows(bus.artifacts, "SELECT status FROM attempts") == [("cancelled",)]
    finally:
        token.undeclare()


def test_a_shared_jobs_progress_reaches_every_live_run_and_the_job_goes_on_when_its_first_run_is_cancelled(
        tmp_path, orchestrator, bus):
    bus.worker()
    waiting = waiting_experiment(tmp_path, 4)
    first = bus.client.submit(waiting).run_ids[0]
    wait_for(lambda: db_rows(bus.artifacts, "SELECT status FROM attempts") == [("running",)], 30, what="the job to start")
    under_first: list[Progress] = []
    under_second: list[Progress] = []
    subs = [bus.session.declare_subscriber(f"mail/run/{first}/progress/**",
                                           lambda s: under_first.append(Progress.decode(s.payload.to_bytes())))]
    second = bus.client.submit(waiting).run_ids[0]
    subs.append(bus.session.declare_subscriber(f"mail/run/{second}/progress/**",
                                               lambda s: under_second.append(Progress.decode(s.payload.to_bytes()))))
    try:
        assert db_rows(bus.artifacts, "SELECT COUNT(*), COUNT(DISTINCT comp_id) FROM run_stages") == [(2, 1)]
        # whoever watches the second run sees the job it shares while the first run still lives
        wait_for(lambda: any(p.run_id == second and p.stage == "wait" for p in under_second), 15,
                 what="progress under the second run")
        job_ids = {p.job_id for p in under_first + under_second}
        assert bus.client.cancel(first).ok
        assert bus.client.wait([second], timeout_s=60)[second].status == "succeeded"
    finally:
        for sub in subs:
            sub.undeclare()
    assert bus.client.status(first).status == "cancelled"
    # the worker ran on: the first attempt finished it (before, it stopped and a second attempt began again)
    assert db_rows(bus.artifacts, "SELECT attempt, status FROM attempts") == [(1, "succeeded")]
    # one job behind both runs' updates; once the first run ended, its last ones went to the second only
    assert len(job_ids) == 1 and None not in job_ids
    # (the stage's opening update, total unknown, may reach the first run's subscriber late: it is not final)
    assert any(p.final for p in under_second) and not any(p.final for p in under_first)


def test_the_workers_on_the_bus_say_what_they_run_and_how_far_it_got(tmp_path, orchestrator, bus, capsys):
    bus.worker(worker_id="w-watched")
    run_id = bus.client.submit(waiting_experiment(tmp_path, 60)).run_ids[0]

    def running_job():
        jobs = [j for info in bus.client.workers() for j in info.jobs]
        return jobs[0] if jobs and jobs[0].done > 0 else None

    job = wait_for(running_job, 30, what="the worker to report its job's progress")
    assert (job.run_id, job.stage, job.kind, job.shard, job.attempt, job.runs) == (run_id, "wait", "svctest_wait", "all", 1, 1)
    assert job.total == 60 and job.unit == "s" and 0 < job.done < 60
    assert main(["workers", "--connect", bus.endpoint]) == 0
    table = capsys.readouterr().out
    assert "w-watched" in table and f"{run_id} wait (svctest_wait)" in table
    # --watch redraws the table in a terminal, and prints each refresh below the last into a file,
    # until stopped, with the job's progress moving on
    for terminal in (True, False):
        screen, stop = io.StringIO(), threading.Event()
        console = Console(file=screen, width=200, force_terminal=terminal)
        watching = threading.Thread(target=watch_workers, args=(bus.client, console, 0.2, stop))
        watching.start()
        wait_for(lambda: len(set(re.findall(r"wait \(svctest_wait\): ([0-9]+)/60 s", screen.getvalue()))) >= 2, 15,
                 what="two different progress readings on the watched table")
        stop.set()
        watching.join(10)
        assert not watching.is_alive()
    assert bus.client.cancel(run_id).ok
    (info,) = wait_for(lambda: [i for i in bus.client.workers() if i.jobs_done == 1], 15, what="the job to end")
    assert info.worker_id == "w-watched" and info.jobs == [] and info.slots == 1


def test_a_worker_taken_for_lost_stops_the_job_that_was_leased_again(tmp_path, orchestrator, bus):
    """The orchestrator leases a job again when its worker's token goes; should that worker still
    run it, its result would be dropped as stale. It asks for its job's state once subscribed."""
    waiting = waiting_experiment(tmp_path, 60)
    bus.client.submit(waiting)
    job, token = _lease_as_probe(bus, "svctest_wait")
    token.undeclare()
    wait_for(lambda: db_rows(bus.artifacts, "SELECT status FROM jobs") == [("pending",)], 15, what="the job to be requeued")
    _run_as_probe(bus, job)
    assert db_rows(bus.artifacts, "SELECT attempt, status FROM attempts") == [(1, "lost")]
    assert db_rows(bus.artifacts, "SELECT status FROM jobs") == [("pending",)]


def test_malformed_messages_are_rejected_and_the_service_keeps_working(tmp_path, orchestrator, bus):
    garbage = [b"", b"not json", b"{}", json.dumps({"worker_id": "../../etc", "slot": -1}).encode(), b"\xff" * 100]
    for key in ("mail/orch/lease", "mail/orch/result/j-1", "mail/orch/submit"):
        for payload in garbage:
            replies = list(bus.session.get(key, payload=payload, timeout=5))
            assert len(replies) == 1
            assert replies[0].err is not None
            assert "malformed" in Ack.decode(replies[0].err.payload.to_bytes()).message
    bus.session.put("mail/run/x/progress/a/b", b"garbage")
    bad_yaml = SubmitReply.decode(next(iter(bus.session.get(
        "mail/orch/submit", timeout=5,
        payload=json.dumps({"main": "e.yaml", "files": {"e.yaml": "name: x\nstages: [1, 2"}}).encode()))).ok.payload.to_bytes())
    assert not bad_yaml.ok and "e.yaml" in bad_yaml.error
    lease = LeaseReply.decode(next(iter(bus.session.get(
        "mail/orch/lease", timeout=5,
        payload=json.dumps({"worker_id": "ghost", "slot": 0, "kinds": ["svctest_count"], "code_versions": {}}).encode()
    ))).ok.payload.to_bytes())
    assert lease.job is None and "liveliness" in lease.reason
    bus.worker()
    run_id = bus.client.submit(two_stage(tmp_path)).run_ids[0]
    assert bus.client.wait([run_id], timeout_s=30)[run_id].status == "succeeded"


def test_a_lease_query_that_overtakes_its_workers_token_waits_for_it_and_gets_the_job(tmp_path, orchestrator, bus):
    run_id = bus.client.submit(two_stage(tmp_path)).run_ids[0]
    wait_for(lambda: db_rows(bus.artifacts, "SELECT 1 FROM jobs WHERE status='pending'"), what="a pending job")
    request = LeaseRequest(worker_id="late", slot=0, kinds=["svctest_count"],
                           code_versions={"svctest_count": registry.code_version("svctest_count")})
    keys = Keys("mail")
    replies = bus.session.get(keys.lease, payload=request.encode(), timeout=5)  # asked before the token exists
    time.sleep(0.3)  # the query is parked by now (lease_park_s is 1 s here)
    token = bus.session.liveliness().declare_token(keys.worker("late"))
    try:
        lease = LeaseReply.decode(next(iter(replies)).ok.payload.to_bytes())
        assert lease.job is not None and lease.job.kind == "svctest_count" and lease.job.run_id == run_id
    finally:
        token.undeclare()


def test_orchestrator_killed_and_restarted_resumes_without_recomputing(tmp_path, endpoint):
    artifacts = tmp_path / "artifacts"
    settings = orchestrator_settings(endpoint, artifacts)
    orch = spawn_orchestrator(settings)
    bus = Bus(endpoint, artifacts, tmp_path / "logs")
    try:
        bus.worker()
        path = write_experiment(tmp_path, """
            name: resume
            stages:
              fast: {kind: svctest_count, items: 4, per_shard: 4}
              slow: {kind: svctest_count, items: 4, per_shard: 2, seconds_per_item: 0.5, offset: 10}
              total: {kind: svctest_total, inputs: {values: slow}}
            """)
        reply = wait_for(lambda: _try_submit(bus.client, path), 30, what="the orchestrator to answer")
        run_id = reply.run_ids[0]
        wait_for(lambda: dict(db_rows(artifacts, "SELECT name, status FROM run_stages")) ==
                 {"fast": "succeeded", "slow": "running", "total": "pending"}, 30, what="fast done, slow running")
        fast_jobs = db_rows(artifacts, "SELECT job_id, attempts FROM jobs JOIN run_stages USING (comp_id)"
                                       " WHERE run_stages.name='fast' AND role='merge'")
        os.kill(orch.pid, signal.SIGKILL)
        orch.join(10)
        orch = spawn_orchestrator(settings)
        status = bus.client.wait([run_id], timeout_s=90)[run_id]
        assert status.status == "succeeded", status.error
        rep = report(artifacts, run_id)
        assert rep["stages"]["total"]["metrics"]["total"] == sum((10 + i) ** 2 for i in range(4))
        # the stage that finished before the crash kept its single attempt and its output
        assert db_rows(artifacts, "SELECT attempts FROM jobs WHERE job_id=?", (fast_jobs[0][0],))[0][0] == fast_jobs[0][1] == 1
        manifest = json.loads((artifacts / rep["stages"]["fast"]["artifact"] / "_COMPLETE.json").read_text())
        assert manifest["job_id"] == fast_jobs[0][0]
    finally:
        bus.close()
        stop_process(orch)


def test_a_second_orchestrator_on_the_same_state_is_refused_and_leaves_the_first_ones_jobs_alone(tmp_path, endpoint):
    """Two orchestrators on one database would requeue each other's leased jobs at start (their
    workers are on the other bus) and lease each other's runs. The second is refused by name, at
    once, by the library and by `mail-lfd serve`; the first's leased job keeps its attempt; once
    the first stops, or is killed, the state is free again."""
    artifacts = tmp_path / "artifacts"
    first = spawn_orchestrator(orchestrator_settings(endpoint, artifacts))
    bus = Bus(endpoint, artifacts, tmp_path / "logs")
    try:
        bus.worker()
        path = two_stage(tmp_path, seconds_per_item=0.5, items=4, per_shard=4)
        run_id = wait_for(lambda: _try_submit(bus.client, path), 30, what="the orchestrator to answer").run_ids[0]
        wait_for(lambda: db_rows(artifacts, "SELECT count(*) FROM jobs WHERE status='leased'")[0][0] == 1, 30,
                 what="a job leased to the first orchestrator's worker")
        other = free_tcp_endpoint()
        with pytest.raises(StateError, match=rf"in use by another orchestrator \(pid {first.pid} on .*listening on {re.escape(endpoint)}\)"):
            Orchestrator(orchestrator_settings(other, artifacts))
        served = subprocess.run([sys.executable, "-m", "orchestrator", "serve", "--artifacts", str(artifacts),
                                 "--listen", other], capture_output=True, text=True, timeout=60)
        assert served.returncode == 2 and "Traceback" not in served.stderr, served.stderr
        assert f"in use by another orchestrator (pid {first.pid}" in served.stderr
        assert bus.client.wait([run_id], timeout_s=60)[run_id].status == "succeeded"
        assert db_rows(artifacts, "SELECT max(attempts) FROM jobs")[0][0] == 1  # nothing was requeued
        os.kill(first.pid, signal.SIGKILL)
        first.join(10)
        Orchestrator(orchestrator_settings(other, artifacts)).start().stop()  # a crash leaves no lock behind
        again = Orchestrator(orchestrator_settings(other, artifacts))  # nor does a clean stop
        again.start().stop()
    finally:
        bus.close()
        stop_process(first)


def _try_submit(client: Client, path: str):
    try:
        return client.submit(path)
    except RuntimeError:
        return None


def test_cli_submit_status_cancel_against_a_served_orchestrator(tmp_path, orchestrator, bus, capsys):
    path = two_stage(tmp_path)
    assert main(["submit", path, "stages.count.items=6", "--connect", bus.endpoint]) == 0
    run_id = capsys.readouterr().out.strip()
    assert run_id.startswith("svc-")
    bus.worker()
    assert bus.client.wait([run_id], timeout_s=60)[run_id].status == "succeeded"
    assert main(["status", run_id, "--connect", bus.endpoint, "--json"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert status[0]["status"] == "succeeded" and status[0]["stages"][0]["metrics"]["n"] == 6
    assert main(["watch", run_id, "--connect", bus.endpoint]) == 0
    assert "MAIL run summary" in capsys.readouterr().out
    assert main(["cancel", run_id, "--connect", bus.endpoint]) == 1  # already finished
    capsys.readouterr()
    for command in ("status", "watch"):  # the orchestrator's refusal, not a traceback
        assert main([command, "no-such-run", "--connect", bus.endpoint]) == 2
        assert capsys.readouterr().err.strip() == "error: no run no-such-run"
    assert main(["submit", path, "stages.count.items=zero", "--connect", bus.endpoint]) == 2
    assert "stages.count.items" in capsys.readouterr().err
