"""The scheduler's decisions on a real SQLite database and artifact directory, without a bus:
retries, stale results, orphaned leases, code versions, --only and --force, recovery."""

from __future__ import annotations

import textwrap

import pytest

from orchestrator.bus.messages import LeaseRequest, ResultReport
from orchestrator.config import resolve
from orchestrator.plan import PlanError
from orchestrator.scheduler import Scheduler
from orchestrator.store.artifacts import ArtifactStore
from orchestrator.store.state import StateDB
from workers.stages import registry

import tests.service.stages  # noqa: F401  (registers the svctest kinds)

KINDS = ["svctest_count", "svctest_total", "svctest_boom", "svctest_wait"]


@pytest.fixture
def sched(tmp_path):
    db = StateDB(tmp_path / "state.sqlite")
    events = []
    s = Scheduler(db, ArtifactStore(tmp_path / "artifacts"), on_event=events.append)
    s.events = events
    yield s
    db.close()


def experiment(tmp_path, body: str, *overrides: str):
    path = tmp_path / "exp.yaml"
    path.write_text(textwrap.dedent(body))
    return resolve(str(path), overrides=overrides)


PIPELINE = """
    name: unit
    stages:
      count: {kind: svctest_count, items: 2, per_shard: 2, retries: 1}
      total: {kind: svctest_total}
    """


def lease(sched, worker="w1", slot=0, kinds=KINDS, versions=None):
    versions = versions if versions is not None else {k: registry.code_version(k) for k in kinds}
    return sched.lease(LeaseRequest(worker_id=worker, slot=slot, kinds=kinds, code_versions=versions))


def finish(sched, job, worker="w1", status="succeeded", metrics=None, error=""):
    return sched.result(ResultReport(job_id=job.job_id, attempt=job.attempt, worker_id=worker, status=status,
                                     metrics=metrics or {}, error=error))


def job_events(sched, job_id, status):
    """The runs on whose event key a job's event of ``status`` went out (a worker stops on
    ``cancelled``, and asks again where it reports on ``shared``)."""
    return sorted(e.run_id for e in sched.events if e.type == "job" and e.status == status and e.job_id == job_id)


def test_a_job_lost_more_often_than_its_retries_fails_the_run(sched, tmp_path):
    (run_id,), _ = sched.submit(experiment(tmp_path, PIPELINE))
    first = lease(sched, "w1").job
    assert first.kind == "svctest_count" and first.shard.index == 0
    assert sched.worker_lost("w1") == 1
    second = lease(sched, "w2").job
    assert second.job_id == first.job_id and second.attempt == 2
    sched.worker_lost("w2")
    status = sched.run_status(run_id)
    assert status.status == "failed"
    assert "was lost on all 2 attempts" in status.error
    assert lease(sched, "w3").job is None


def test_stale_results_are_acknowledged_but_change_nothing(sched, tmp_path):
    (run_id,), _ = sched.submit(experiment(tmp_path, PIPELINE))
    job = lease(sched, "w1").job
    sched.worker_lost("w1")
    retry = lease(sched, "w2").job
    ack = finish(sched, job, "w1", status="failed", error="late and wrong")
    assert ack.ok and "stale" in ack.message
    assert sched.run_status(run_id).status == "running"
    assert retry.attempt == 2


def test_a_slot_asking_again_gives_back_the_job_it_lost_track_of(sched, tmp_path):
    sched.submit(experiment(tmp_path, PIPELINE))
    job = lease(sched, "w1", slot=0).job
    again = lease(sched, "w1", slot=0).job
    assert again.job_id == job.job_id and again.attempt == 2


def test_workers_with_other_code_are_refused_with_a_reason(sched, tmp_path):
    sched.submit(experiment(tmp_path, PIPELINE))
    reply = lease(sched, versions={k: "0000" for k in KINDS})
    assert reply.job is None and "code version differs" in reply.reason and "svctest_count" in reply.reason
    assert lease(sched, kinds=["svctest_boom"]).reason == "no job"


def test_only_plans_the_named_stages_and_what_they_need(sched, tmp_path):
    body = PIPELINE + "  other: {kind: svctest_count, items: 1, per_shard: 1, offset: 5}\n"
    (run_id,), _ = sched.submit(experiment(tmp_path, body), only=["total"])
    assert [s.name for s in sched.run_status(run_id).stages] == ["count", "total"]
    with pytest.raises(PlanError, match="unknown stage"):
        sched.submit(experiment(tmp_path, body), only=["nope"])
    with pytest.raises(PlanError, match="not in the plan"):
        sched.submit(experiment(tmp_path, body), only=["count"], force=["total"])


def test_a_failed_shard_fails_the_run_and_cancels_its_siblings(sched, tmp_path):
    (run_id,), _ = sched.submit(experiment(tmp_path, PIPELINE, "stages.count.items=4"))
    a = lease(sched, "w1", slot=0).job
    b = lease(sched, "w1", slot=1).job
    finish(sched, a, status="failed", error="ValueError: bad particle")
    status = sched.run_status(run_id)
    assert status.status == "failed" and "bad particle" in status.error and "shard 0" in status.error
    assert sched.db.one("SELECT status FROM jobs WHERE job_id=?", (b.job_id,))["status"] == "cancelled"
    assert job_events(sched, b.job_id, "cancelled") == [run_id]  # its worker stops on this
    assert [e.status for e in sched.events if e.type == "run"][-1] == "failed"


def test_recover_requeues_jobs_of_workers_that_did_not_return(sched, tmp_path):
    sched.submit(experiment(tmp_path, PIPELINE, "stages.count.items=4"))
    gone = lease(sched, "gone", slot=0).job
    kept = lease(sched, "kept", slot=0).job
    sched.recover(alive_workers={"kept"})
    rows = {r["job_id"]: r["status"] for r in sched.db.query("SELECT job_id, status FROM jobs")}
    assert rows[gone.job_id] == "pending" and rows[kept.job_id] == "leased"


def test_events_are_published_only_after_the_transaction_commits(sched, tmp_path):
    seen_committed = []

    def check(event):
        # a second connection sees only committed rows
        import sqlite3

        con = sqlite3.connect(sched.db.path)
        seen_committed.append(con.execute("SELECT COUNT(*) FROM runs").fetchone()[0])
        con.close()

    sched._on_event = check
    sched.submit(experiment(tmp_path, PIPELINE))
    assert seen_committed and all(n == 1 for n in seen_committed)


def test_a_job_handed_back_by_a_stopping_worker_is_leased_again(sched, tmp_path):
    (run_id,), _ = sched.submit(experiment(tmp_path, PIPELINE))
    job = lease(sched, "w1").job
    ack = finish(sched, job, "w1", status="cancelled")
    assert ack.ok and "leased again" in ack.message
    again = lease(sched, "w2").job
    assert again.job_id == job.job_id and again.attempt == 2
    assert sched.run_status(run_id).status == "running"


WAIT = """
    name: unit
    stages:
      wait: {kind: svctest_wait, max_seconds: 60}
    """


def test_a_shared_job_is_cancelled_only_when_no_live_run_needs_it_and_every_attached_run_hears_it(sched, tmp_path):
    (first,), _ = sched.submit(experiment(tmp_path, WAIT))
    job = lease(sched).job
    assert [(t.run_id, t.stage) for t in sched.job_state(job.job_id).targets] == [(first, "wait")]
    (second,), _ = sched.submit(experiment(tmp_path, WAIT))
    # the worker hears on the first run's key that a second run shares the job, and asks where it reports
    assert job_events(sched, job.job_id, "shared") == sorted([first, second])
    assert [(t.run_id, t.stage) for t in sched.job_state(job.job_id).targets] == [(first, "wait"), (second, "wait")]
    assert sched.cancel(first).ok
    state = sched.job_state(job.job_id)
    assert (state.status, [t.run_id for t in state.targets]) == ("leased", [second])
    assert job_events(sched, job.job_id, "cancelled") == []
    assert sched.cancel(second).ok
    state = sched.job_state(job.job_id)
    assert (state.status, state.attempt, state.targets) == ("cancelled", 1, [])
    # the lease named the first run, whose key the worker listens on although that run has ended
    assert job.run_id == first and job_events(sched, job.job_id, "cancelled") == sorted([first, second])
    assert sched.job_state("j-nothing") is None
