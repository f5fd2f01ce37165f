"""Checkpoints for real: a stage saving through `ctx.save_checkpoint` in a spawned worker, the
worker SIGKILLed mid-job, and another worker resuming the job from the checkpoint in the
artifact store (loopback zenoh, SQLite state, artifacts on disk)."""

from __future__ import annotations

import json
import os
import signal
import textwrap

from orchestrator.store.artifacts import checkpoint_key

from tests.service.harness import db_rows, wait_for

STEPS = 40


def write_experiment(tmp_path, steps: int, seconds_per_step: float) -> str:
    path = tmp_path / "ckpt.yaml"
    path.write_text(textwrap.dedent(f"""
        name: ckpt
        stages:
          count: {{kind: svctest_checkpointed, steps: {steps}, seconds_per_step: {seconds_per_step}}}
        """))
    return str(path)




def job_output(artifacts) -> str | None:
    """The artifact key the (single) checkpointed job writes, from the orchestrator's SQLite state."""
    rows = db_rows(artifacts, "SELECT jobs.output FROM jobs JOIN computations USING (comp_id)"
                              " WHERE computations.kind='svctest_checkpointed'")
    assert len(rows) <= 1, rows
    return rows[0][0] if rows else None


def read_checkpoint(path) -> dict | None:
    try:
        return json.loads(path.read_bytes())
    except FileNotFoundError:
        return None


def stage_report(artifacts, run_id) -> dict:
    return json.loads((artifacts / "runs" / run_id / "report.json").read_text())["stages"]["count"]


def test_worker_killed_mid_job_resumes_from_its_checkpoint_on_another_worker(tmp_path, orchestrator, bus):
    first = bus.worker()
    reply = bus.client.submit(write_experiment(tmp_path, STEPS, 0.1))
    assert reply.ok, reply.error
    (run_id,) = reply.run_ids
    output = wait_for(lambda: job_output(bus.artifacts), 15, what="the job in the state db")
    assert checkpoint_key(output) == f"checkpoints/{output}"
    ckpt_dir = bus.artifacts / "checkpoints" / output
    ckpt_file = ckpt_dir / "checkpoint.pt"

    wait_for(lambda: (read_checkpoint(ckpt_file) or {}).get("step", 0) >= 5, 30, interval=0.02,
             what="five checkpointed steps")
    os.kill(first.pid, signal.SIGKILL)
    first.join(10)
    assert first.exitcode == -signal.SIGKILL
    # what the dead worker left behind: part of the count, all of it done by that worker
    at_kill = read_checkpoint(ckpt_file)
    assert 5 <= at_kill["step"] < STEPS, at_kill
    assert at_kill["pids"] == [first.pid]
    assert at_kill["sum"] == sum(range(at_kill["step"]))
    assert not (bus.artifacts / output).exists()  # nothing published yet

    second = bus.worker()
    status = bus.client.wait([run_id], timeout_s=60)[run_id]
    assert status.status == "succeeded", status.error

    stage = stage_report(bus.artifacts, run_id)
    assert stage["artifact"] == output
    metrics = stage["metrics"]
    # picked up exactly where the killed worker stopped: not from zero, no step done twice
    assert metrics["resumed_from"] == at_kill["step"] > 0
    assert metrics["steps_run_here"] == STEPS - at_kill["step"]
    assert metrics["resumed_from"] + metrics["steps_run_here"] == metrics["final_step"] == STEPS
    assert metrics["sum"] == sum(range(STEPS))
    assert metrics["pids"] == [first.pid, second.pid]
    assert json.loads((bus.artifacts / output / "count.json").read_text())["step"] == STEPS
    assert (bus.artifacts / output / "_COMPLETE.json").is_file()

    attempts = db_rows(bus.artifacts, "SELECT attempt, worker_id, status FROM attempts ORDER BY started")
    assert [(a, s) for a, _, s in attempts] == [(1, "lost"), (2, "succeeded")]
    assert str(first.pid) in attempts[0][1] and str(second.pid) in attempts[1][1]

    # the runtime removed the checkpoint once the output was published
    assert not ckpt_dir.exists()
    assert not list((bus.artifacts / "checkpoints").rglob("checkpoint.pt"))


def test_job_succeeding_first_try_leaves_no_checkpoint(tmp_path, orchestrator, bus):
    worker = bus.worker()
    steps = 10
    run_id = bus.client.submit(write_experiment(tmp_path, steps, 0.1)).run_ids[0]
    output = wait_for(lambda: job_output(bus.artifacts), 15, what="the job in the state db")
    ckpt_dir = bus.artifacts / "checkpoints" / output
    # checkpoints really are written while the job runs...
    seen = wait_for(lambda: read_checkpoint(ckpt_dir / "checkpoint.pt"), 30, interval=0.02, what="a checkpoint")
    assert 1 <= seen["step"] <= steps and seen["pids"] == [worker.pid]

    status = bus.client.wait([run_id], timeout_s=30)[run_id]
    assert status.status == "succeeded", status.error
    metrics = stage_report(bus.artifacts, run_id)["metrics"]
    assert metrics["resumed_from"] == 0
    assert metrics["steps_run_here"] == metrics["final_step"] == steps
    assert metrics["pids"] == [worker.pid]
    assert [s for (s,) in db_rows(bus.artifacts, "SELECT status FROM attempts")] == ["succeeded"]
    # ...and gone once the output is published, with none copied into the output
    assert (bus.artifacts / output / "_COMPLETE.json").is_file()
    assert not ckpt_dir.exists()
    assert not list(bus.artifacts.rglob("checkpoint.pt"))
