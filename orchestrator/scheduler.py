"""The scheduler: every decision about runs, stages, computations and jobs.

It knows nothing of zenoh. The service feeds it validated messages and liveliness changes, and
it answers with messages; every state change is a SQLite transaction first and an event second,
so a crash between the two loses at most a notification, never state.

Life of a stage in a run: `pending` until its inputs have succeeded, then either `succeeded`
at once (a complete output with its fingerprint exists: cached), attached to a computation that
another run already started (shared), or the owner of a new computation whose jobs (one, or
shards plus a merge) workers lease.
"""

from __future__ import annotations

import logging
import time
import traceback
import uuid
from collections.abc import Callable
from typing import Any, Literal

from orchestrator.bus.messages import (
    Ack,
    InputRef,
    JobSpec,
    JobState,
    JobTarget,
    LeaseReply,
    LeaseRequest,
    MAX_JOB_TARGETS,
    ResultReport,
    RunEvent,
    RunList,
    RunStatus,
    ShardSpec,
    StageStatus,
)
from orchestrator.plan import PlanError, StageNode, make_plan
from orchestrator.report import write_report
from orchestrator.store.artifacts import ArtifactStore, run_key, shard_key, shards_key, stage_key
from orchestrator.store.state import StateDB, dumps, loads
from workers.stages import registry
from workers.stages.base import Upstream

log = logging.getLogger("mail.scheduler")

TERMINAL = ("succeeded", "failed", "cancelled")


def new_id(prefix: str) -> str:
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


def new_run_id(name: str) -> str:
    safe = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in name)[:40] or "run"
    return f"{safe}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:4]}"


class Scheduler:
    def __init__(
        self,
        db: StateDB,
        store: ArtifactStore,
        on_event: Callable[[RunEvent], None] = lambda e: None,
        on_jobs_available: Callable[[], None] = lambda: None,
    ):
        self.db = db
        self.store = store
        self._on_event = on_event
        self._on_jobs_available = on_jobs_available

    # -- submission ----------------------------------------------------------------------------

    def submit(self, resolved: list[Any], only: list[str] = (), force: list[str] = ()) -> tuple[list[str], str | None]:
        """Plan every resolved experiment (one per sweep point) and start them. Raises PlanError."""
        from orchestrator.config import dump_resolved

        plans = [make_plan(r.experiment, list(only) or None) for r in resolved]
        for plan in plans:
            unknown = [f for f in force if f not in plan.nodes]
            if unknown:
                raise PlanError(f"--force names stage(s) not in the plan: {', '.join(unknown)}; planned: {', '.join(plan.nodes)}")
        sweep_id = new_id("sweep") if len(resolved) > 1 else None
        run_ids = []
        for r, plan in zip(resolved, plans):
            run_id = new_run_id(plan.name)
            config_yaml = dump_resolved(r.experiment)
            now = time.time()
            with self.db.transaction() as c:
                c.execute(
                    "INSERT INTO runs (run_id, name, sweep_id, status, created, updated, config_yaml, point_json, force_json)"
                    " VALUES (?,?,?,?,?,?,?,?,?)",
                    (run_id, plan.name, sweep_id, "running", now, now, config_yaml, dumps(r.point), dumps(list(force))),
                )
                for pos, node in enumerate(plan.nodes.values()):
                    c.execute(
                        "INSERT INTO run_stages (run_id, name, position, kind, fingerprint, deps_json, node_json, status)"
                        " VALUES (?,?,?,?,?,?,?,?)",
                        (run_id, node.name, pos, node.kind, node.fingerprint, dumps(list(node.deps)), dumps(node.to_json()), "pending"),
                    )
            self.store.write_file(run_key(run_id), "config.yaml", config_yaml)
            self._event(RunEvent(run_id=run_id, type="run", status="running", message=f"submitted {plan.name}"))
            run_ids.append(run_id)
        for run_id in run_ids:
            self.advance(run_id)
        return run_ids, sweep_id

    # -- advancing runs ------------------------------------------------------------------------

    def advance(self, run_id: str) -> None:
        """Start every stage whose inputs are ready; finish the run when nothing is left."""
        jobs_added = False
        with self.db.transaction():
            run = self.db.one("SELECT * FROM runs WHERE run_id=?", (run_id,))
            if run is None or run["status"] != "running":
                return
            rows = self.db.query("SELECT * FROM run_stages WHERE run_id=? ORDER BY position", (run_id,))
            status = {r["name"]: r["status"] for r in rows}
            force = set(loads(run["force_json"], []))
            for row in rows:
                if row["status"] != "pending":
                    continue
                deps = loads(row["deps_json"], [])
                if not all(status[d] == "succeeded" for d in deps):
                    continue
                node = StageNode.from_json(loads(row["node_json"]))
                status[node.name] = "running"
                if node.name not in force:
                    manifest = self.store.manifest(stage_key(node.kind, node.fingerprint))
                    if manifest is not None:
                        self._stage_done(run_id, node.name, stage_key(node.kind, node.fingerprint), manifest.get("metrics", {}), cached=True)
                        status[node.name] = "succeeded"
                        continue
                    active = self.db.one(
                        "SELECT comp_id FROM computations WHERE fingerprint=? AND status='running' ORDER BY created LIMIT 1",
                        (node.fingerprint,),
                    )
                    if active is not None:
                        self._attach(run_id, node.name, active["comp_id"], cached=True)
                        continue
                try:
                    self._create_computation(run_id, node, forced=node.name in force)
                    jobs_added = True
                except Exception as e:  # a stage's own planning code failed: the run fails, clearly
                    detail = f"{type(e).__name__}: {e}"
                    self._fail_runs_of_stage(run_id, node.name, f"stage {node.name!r} could not be planned: {detail}",
                                             tb=traceback.format_exc())
                    return
            if all(s == "succeeded" for s in status.values()):
                self._finish_run(run_id, "succeeded")
        if jobs_added:
            self._on_jobs_available()

    def _create_computation(self, run_id: str, node: StageNode, forced: bool) -> None:
        upstream_rows = {
            r["name"]: r
            for r in self.db.query(
                f"SELECT * FROM run_stages WHERE run_id=? AND name IN ({','.join('?' * len(node.deps))})",
                (run_id, *node.deps),
            )
        } if node.deps else {}
        inputs = {
            slot: [
                InputRef(
                    stage=u,
                    kind=upstream_rows[u]["kind"],
                    fingerprint=upstream_rows[u]["fingerprint"],
                    location=upstream_rows[u]["artifact"],
                    metrics=loads(upstream_rows[u]["metrics_json"], {}),
                )
                for u in ups
            ]
            for slot, ups in node.inputs.items()
        }
        upstream = {slot: [Upstream(r.stage, r.kind, r.fingerprint, r.metrics) for r in refs] for slot, refs in inputs.items()}
        shards = node.stage().shards(upstream)
        comp_id = new_id("c")
        now = time.time()
        spec = {"node": node.to_json(), "inputs": {s: [r.model_dump() for r in refs] for s, refs in inputs.items()}}
        c = self.db.conn
        c.execute(
            "INSERT INTO computations (comp_id, fingerprint, kind, status, forced, spec_json, artifact, created)"
            " VALUES (?,?,?,?,?,?,?,?)",
            (comp_id, node.fingerprint, node.kind, "running", int(forced), dumps(spec), stage_key(node.kind, node.fingerprint), now),
        )
        attempts = node.retries + 1
        if shards is None:
            self._insert_job(comp_id, "run", None, None, "pending", attempts, stage_key(node.kind, node.fingerprint), now)
        else:
            all_done = True
            for shard in shards:
                out = shard_key(node.kind, node.fingerprint, shard.index)
                manifest = None if forced else self.store.manifest(out)
                shard_json = dumps({"index": shard.index, "count": shard.count, "params": shard.params})
                job_id = self._insert_job(comp_id, "run", shard.index, shard_json, "pending" if manifest is None else "succeeded",
                                          attempts, out, now)
                if manifest is not None:
                    c.execute("UPDATE jobs SET metrics_json=?, finished_at=? WHERE job_id=?",
                              (dumps(manifest.get("metrics", {})), now, job_id))
                all_done &= manifest is not None
            self._insert_job(comp_id, "merge", None, None, "pending" if all_done else "waiting", attempts,
                             stage_key(node.kind, node.fingerprint), now)
        self._attach(run_id, node.name, comp_id, cached=False)

    def _insert_job(self, comp_id: str, role: str, shard_index: int | None, shard_json: str | None, status: str,
                    max_attempts: int, output: str, now: float) -> str:
        job_id = new_id("j")
        self.db.conn.execute(
            "INSERT INTO jobs (job_id, comp_id, role, shard_index, shard_json, status, max_attempts, output, created)"
            " VALUES (?,?,?,?,?,?,?,?,?)",
            (job_id, comp_id, role, shard_index, shard_json, status, max_attempts, output, now),
        )
        return job_id

    def _attach(self, run_id: str, name: str, comp_id: str, cached: bool) -> None:
        self.db.conn.execute(
            "UPDATE run_stages SET status='running', comp_id=?, cached=?, started=? WHERE run_id=? AND name=?",
            (comp_id, int(cached), time.time(), run_id, name),
        )
        self._event(RunEvent(run_id=run_id, type="stage", stage=name, status="running", cached=cached,
                             message="shared with a computation already running" if cached else ""))
        # A worker running one of its jobs asks again where its progress goes when it hears this.
        for job in self.db.query("SELECT * FROM jobs WHERE comp_id=? AND status='leased'", (comp_id,)):
            self._job_event(job, "shared", f"now also reports to {run_id}", attached="all")
        self._write_report(run_id)

    def _stage_done(self, run_id: str, name: str, artifact: str, metrics: dict[str, Any], cached: bool) -> None:
        self.db.conn.execute(
            "UPDATE run_stages SET status='succeeded', artifact=?, metrics_json=?, cached=MAX(cached, ?), finished=?,"
            " started=COALESCE(started, ?) WHERE run_id=? AND name=?",
            (artifact, dumps(metrics), int(cached), time.time(), time.time(), run_id, name),
        )
        self._event(RunEvent(run_id=run_id, type="stage", stage=name, status="succeeded", cached=cached))
        self._write_report(run_id)

    def _finish_run(self, run_id: str, status: str, error: str = "") -> None:
        self.db.conn.execute("UPDATE runs SET status=?, error=?, updated=? WHERE run_id=?", (status, error, time.time(), run_id))
        self._event(RunEvent(run_id=run_id, type="run", status=status, message=error))
        self._write_report(run_id)

    def _fail_runs_of_stage(self, run_id: str, name: str, error: str, tb: str = "") -> None:
        self.db.conn.execute(
            "UPDATE run_stages SET status='failed', error=?, finished=? WHERE run_id=? AND name=?",
            (error + (f"\n{tb}" if tb else ""), time.time(), run_id, name),
        )
        self._event(RunEvent(run_id=run_id, type="stage", stage=name, status="failed", message=error))
        self._cancel_rest(run_id)
        self._finish_run(run_id, "failed", error)

    def _cancel_rest(self, run_id: str) -> None:
        """Stop what this run still has queued, except work another live run shares."""
        rows = self.db.query("SELECT name, comp_id FROM run_stages WHERE run_id=? AND status IN ('pending','running')", (run_id,))
        for r in rows:
            self.db.conn.execute("UPDATE run_stages SET status='cancelled', finished=? WHERE run_id=? AND name=?",
                                  (time.time(), run_id, r["name"]))
            if r["comp_id"]:
                self._release_computation(r["comp_id"], run_id)

    def _release_computation(self, comp_id: str, run_id: str) -> None:
        others = self.db.one(
            "SELECT COUNT(*) AS n FROM run_stages rs JOIN runs ON runs.run_id = rs.run_id"
            " WHERE rs.comp_id=? AND rs.run_id != ? AND rs.status='running' AND runs.status='running'",
            (comp_id, run_id),
        )["n"]
        if others == 0:
            self.db.conn.execute("UPDATE computations SET status='cancelled', finished=? WHERE comp_id=? AND status='running'",
                                  (time.time(), comp_id))
            self._cancel_jobs(comp_id)

    def _cancel_jobs(self, comp_id: str) -> None:
        """Cancel a computation's unfinished jobs. A worker stops on its job's own event, not on
        its run's end, because a job another live run shares must go on; the event goes to every
        run attached, ended or not, since the run named in the worker's lease may have ended."""
        leased = self.db.query("SELECT * FROM jobs WHERE comp_id=? AND status='leased'", (comp_id,))
        self.db.conn.execute("UPDATE jobs SET status='cancelled' WHERE comp_id=? AND status IN ('pending','waiting','leased')",
                              (comp_id,))
        for job in leased:
            self._job_event(job, "cancelled", attached="all")

    # -- leasing -------------------------------------------------------------------------------

    def lease(self, req: LeaseRequest) -> LeaseReply:
        """A job for a worker the bus knows (the service checks its liveliness token first)."""
        with self.db.transaction() as c:
            for orphan in self.db.query("SELECT * FROM jobs WHERE status='leased' AND worker_id=? AND slot=?",
                                        (req.worker_id, req.slot)):
                self._requeue(orphan, f"worker {req.worker_id} slot {req.slot} asked for a new job while holding it")
            candidates = self.db.query(
                "SELECT jobs.*, computations.kind AS kind, computations.spec_json AS spec_json, computations.forced AS forced"
                " FROM jobs JOIN computations ON computations.comp_id = jobs.comp_id"
                " WHERE jobs.status='pending' AND computations.status='running' ORDER BY jobs.created, jobs.shard_index",
            )
            mismatched = set()
            for job in candidates:
                kind = job["kind"]
                if kind not in req.kinds:
                    continue
                if req.code_versions.get(kind) != registry.code_version(kind):
                    mismatched.add(kind)
                    continue
                live = self._live_stages(job["comp_id"], limit=1)
                if not live:
                    continue
                run_stage = live[0]
                attempt = job["attempts"] + 1
                now = time.time()
                c.execute("UPDATE jobs SET status='leased', attempts=?, worker_id=?, slot=?, leased_at=? WHERE job_id=?",
                          (attempt, req.worker_id, req.slot, now, job["job_id"]))
                c.execute("INSERT INTO attempts (job_id, attempt, worker_id, started, status) VALUES (?,?,?,?,?)",
                          (job["job_id"], attempt, req.worker_id, now, "running"))
                spec = self._job_spec(job, attempt, run_stage["run_id"], run_stage["name"])
                self._event(RunEvent(run_id=spec.run_id, type="job", stage=spec.stage, status="leased", job_id=spec.job_id,
                                     message=f"{spec.job_id} ({_job_label(job)}) attempt {attempt} to {req.worker_id}"))
                return LeaseReply(job=spec)
        if mismatched:
            return LeaseReply(reason=f"code version differs from the orchestrator's for {', '.join(sorted(mismatched))}: "
                                     "update this worker to the same version")
        return LeaseReply(reason="no job")

    def _job_spec(self, job: Any, attempt: int, run_id: str, stage: str) -> JobSpec:
        spec = loads(job["spec_json"])
        node = spec["node"]
        shard_locations: list[str] = []
        if job["role"] == "merge":
            shard_locations = [r["output"] for r in self.db.query(
                "SELECT output FROM jobs WHERE comp_id=? AND role='run' ORDER BY shard_index", (job["comp_id"],))]
        shard = ShardSpec(**loads(job["shard_json"])) if job["shard_json"] else None
        return JobSpec(
            job_id=job["job_id"], attempt=attempt, run_id=run_id, stage=stage, kind=node["kind"], role=job["role"],
            fingerprint=node["fingerprint"], seed=node["seed"], config=node["config"],
            inputs={s: [InputRef(**r) for r in refs] for s, refs in spec["inputs"].items()},
            shard=shard, shard_locations=shard_locations, output=job["output"], artifact_root=self.store.root,
            replace=bool(job["forced"]),
        )

    def has_pending(self) -> bool:
        return self.db.one(
            "SELECT 1 FROM jobs JOIN computations ON computations.comp_id = jobs.comp_id"
            " WHERE jobs.status='pending' AND computations.status='running' LIMIT 1") is not None

    # -- results and failures ------------------------------------------------------------------

    def result(self, rep: ResultReport) -> Ack:
        jobs_added = False
        affected: list[str] = []
        with self.db.transaction() as c:
            job = self.db.one("SELECT * FROM jobs WHERE job_id=?", (rep.job_id,))
            if job is None:
                return Ack(ok=False, message=f"unknown job {rep.job_id}")
            now = time.time()
            current = job["attempts"] == rep.attempt and job["worker_id"] == rep.worker_id
            if current and job["status"] == "cancelled":
                c.execute("UPDATE attempts SET finished=?, status=?, error=? WHERE job_id=? AND attempt=?",
                          (now, "cancelled" if rep.status == "cancelled" else f"{rep.status} after cancel", rep.error,
                           rep.job_id, rep.attempt))
                return Ack(ok=True, message=f"{rep.job_id} was cancelled; result discarded")
            if not current or job["status"] != "leased":
                return Ack(ok=True, message=f"stale result for {rep.job_id} attempt {rep.attempt} ignored (job is {job['status']})")
            c.execute("UPDATE attempts SET finished=?, status=?, error=? WHERE job_id=? AND attempt=?",
                      (now, rep.status, rep.error, rep.job_id, rep.attempt))
            comp = self.db.one("SELECT * FROM computations WHERE comp_id=?", (job["comp_id"],))
            if rep.status == "cancelled":
                # the run was not cancelled (that case is above): the worker is shutting down
                self._requeue(job, f"worker {rep.worker_id} gave the job back while shutting down")
                ack, jobs_added = Ack(ok=True, message="job leased again"), True
            elif rep.status == "failed":
                c.execute("UPDATE jobs SET status='failed', finished_at=?, error=? WHERE job_id=?", (now, rep.error, rep.job_id))
                self._fail_computation(comp, f"{_job_label(job)} failed on {rep.worker_id}: {rep.error}", rep.traceback)
                ack = Ack(ok=True, message="failure recorded")
            else:
                affected, jobs_added = self._job_succeeded(job, comp, rep.metrics, now)
                ack = Ack(ok=True, message="recorded")
        for run_id in affected:
            self.advance(run_id)
        if jobs_added:
            self._on_jobs_available()
        return ack

    def _job_succeeded(self, job: Any, comp: Any, metrics: dict[str, Any], now: float) -> tuple[list[str], bool]:
        """A shard unlocks the merge when it is the last; a whole output finishes the stage in
        every run attached to it. Returns the runs to advance and whether jobs were added."""
        c = self.db.conn
        c.execute("UPDATE jobs SET status='succeeded', finished_at=?, metrics_json=? WHERE job_id=?",
                  (now, dumps(metrics), job["job_id"]))
        self._job_event(job, "succeeded")
        if job["role"] == "run" and job["shard_index"] is not None:
            left = self.db.one("SELECT COUNT(*) AS n FROM jobs WHERE comp_id=? AND role='run' AND status!='succeeded'",
                               (job["comp_id"],))["n"]
            if left:
                return [], False
            c.execute("UPDATE jobs SET status='pending' WHERE comp_id=? AND role='merge' AND status='waiting'", (job["comp_id"],))
            return [], True
        c.execute("UPDATE computations SET status='succeeded', metrics_json=?, finished=? WHERE comp_id=?",
                  (dumps(metrics), now, comp["comp_id"]))
        if job["role"] == "merge":  # the merged output is complete: its shards are only garbage now
            key = shards_key(comp["kind"], comp["fingerprint"])
            self.db.after_commit(lambda: self.store.remove(key))
        affected = []
        for rs in self.db.query("SELECT run_id, name, cached FROM run_stages WHERE comp_id=? AND status='running'",
                                (comp["comp_id"],)):
            self._stage_done(rs["run_id"], rs["name"], comp["artifact"], metrics, cached=bool(rs["cached"]))
            affected.append(rs["run_id"])
        return affected, False

    def _fail_computation(self, comp: Any, error: str, tb: str = "") -> None:
        now = time.time()
        self.db.conn.execute("UPDATE computations SET status='failed', error=?, finished=? WHERE comp_id=?",
                              (error, now, comp["comp_id"]))
        self._cancel_jobs(comp["comp_id"])
        for rs in self.db.query("SELECT run_id, name FROM run_stages WHERE comp_id=? AND status='running'", (comp["comp_id"],)):
            self._fail_runs_of_stage(rs["run_id"], rs["name"], f"stage {rs['name']!r}: {error}", tb)

    def worker_lost(self, worker_id: str) -> int:
        """Lease the jobs of a worker whose liveliness token disappeared again; returns how many."""
        with self.db.transaction():
            jobs = self.db.query("SELECT * FROM jobs WHERE status='leased' AND worker_id=?", (worker_id,))
            for job in jobs:
                self._requeue(job, f"worker {worker_id} was lost")
        if jobs:
            self._on_jobs_available()
        return len(jobs)

    def recover(self, alive_workers: set[str]) -> None:
        """After a restart: jobs held by workers that are gone are leased again; runs go on."""
        with self.db.transaction():
            for job in self.db.query("SELECT * FROM jobs WHERE status='leased'"):
                if job["worker_id"] not in alive_workers:
                    self._requeue(job, f"worker {job['worker_id']} did not come back after the orchestrator restarted")
        for run in self.db.query("SELECT run_id FROM runs WHERE status='running'"):
            self.advance(run["run_id"])
        self._on_jobs_available()

    def _requeue(self, job: Any, reason: str) -> None:
        now = time.time()
        c = self.db.conn
        c.execute("UPDATE attempts SET finished=?, status='lost', error=? WHERE job_id=? AND attempt=?",
                  (now, reason, job["job_id"], job["attempts"]))
        if job["attempts"] < job["max_attempts"]:
            c.execute("UPDATE jobs SET status='pending', worker_id=NULL, slot=NULL, leased_at=NULL WHERE job_id=?", (job["job_id"],))
            self._job_event(job, "requeued", f"{reason}; attempt {job['attempts']} of {job['max_attempts']}")
        else:
            c.execute("UPDATE jobs SET status='failed', finished_at=?, error=? WHERE job_id=?", (now, reason, job["job_id"]))
            comp = self.db.one("SELECT * FROM computations WHERE comp_id=?", (job["comp_id"],))
            self._fail_computation(comp, f"{_job_label(job)}: {reason} on all {job['max_attempts']} attempts")

    def _job_event(self, job: Any, status: str, message: str = "", attached: Literal["running", "all"] = "running") -> None:
        """An event of one job on the event key of each run whose stage is attached to its
        computation: the running ones, or (``attached="all"``) every one."""
        only_running = " AND status='running'" if attached == "running" else ""
        for rs in self.db.query(f"SELECT run_id, name FROM run_stages WHERE comp_id=?{only_running}", (job["comp_id"],)):
            self._event(RunEvent(run_id=rs["run_id"], type="job", stage=rs["name"], status=status, job_id=job["job_id"],
                                 message=f"{job['job_id']} ({_job_label(job)}) {message}".strip()))

    # -- cancellation and status ---------------------------------------------------------------

    def cancel(self, run_id: str) -> Ack:
        with self.db.transaction():
            run = self.db.one("SELECT status FROM runs WHERE run_id=?", (run_id,))
            if run is None:
                return Ack(ok=False, message=f"no run {run_id}")
            if run["status"] != "running":
                return Ack(ok=False, message=f"run {run_id} is already {run['status']}")
            self._cancel_rest(run_id)
            self._finish_run(run_id, "cancelled", "cancelled by request")
        return Ack(ok=True, message=f"run {run_id} cancelled")

    def job_state(self, job_id: str) -> JobState | None:
        job = self.db.one("SELECT status, attempts, comp_id FROM jobs WHERE job_id=?", (job_id,))
        if job is None:
            return None
        targets = [JobTarget(run_id=rs["run_id"], stage=rs["name"]) for rs in self._live_stages(job["comp_id"])]
        return JobState(job_id=job_id, status=job["status"], attempt=job["attempts"], targets=targets[:MAX_JOB_TARGETS])

    def _live_stages(self, comp_id: str, limit: int = -1) -> list[Any]:
        """The stages of the live runs attached to a computation, oldest run first: a lease names
        the first, and the job's progress goes to every one."""
        return self.db.query(
            "SELECT rs.run_id, rs.name FROM run_stages rs JOIN runs ON runs.run_id = rs.run_id"
            " WHERE rs.comp_id=? AND rs.status='running' AND runs.status='running' ORDER BY runs.created LIMIT ?",
            (comp_id, limit),
        )

    def run_status(self, run_id: str) -> RunStatus | None:
        run = self.db.one("SELECT * FROM runs WHERE run_id=?", (run_id,))
        if run is None:
            return None
        stages = []
        for rs in self.db.query("SELECT * FROM run_stages WHERE run_id=? ORDER BY position", (run_id,)):
            total = done = 0
            if rs["comp_id"]:
                counts = self.db.one(
                    "SELECT COUNT(*) AS total, SUM(status='succeeded') AS done FROM jobs WHERE comp_id=?", (rs["comp_id"],))
                total, done = counts["total"], counts["done"] or 0
            stages.append(StageStatus(name=rs["name"], kind=rs["kind"], status=rs["status"], fingerprint=rs["fingerprint"],
                                      cached=bool(rs["cached"]), artifact=rs["artifact"], error=rs["error"],
                                      jobs_total=total, jobs_done=done, metrics=loads(rs["metrics_json"], {}),
                                      duration_s=(rs["finished"] - rs["started"]) if rs["started"] and rs["finished"] else None))
        return RunStatus(run_id=run_id, name=run["name"], status=run["status"], sweep_id=run["sweep_id"],
                         created=run["created"], error=run["error"], stages=stages)

    def list_runs(self, limit: int = 50) -> RunList:
        rows = self.db.query("SELECT run_id FROM runs ORDER BY created DESC LIMIT ?", (limit,))
        return RunList(runs=[s for r in rows if (s := self.run_status(r["run_id"])) is not None])

    # -- plumbing ------------------------------------------------------------------------------

    def _event(self, event: RunEvent) -> None:
        self.db.add_event(event.run_id, event.type, event.status, event.stage, event.message)
        self.db.after_commit(lambda: self._on_event(event))

    def _write_report(self, run_id: str) -> None:
        """The report is a view of the state, rewritten at every change: one that cannot be
        rendered is logged and skipped, never allowed to stop the scheduling that called it."""
        try:
            write_report(self.db, self.store, run_id)
        except Exception:
            log.exception("could not write the report of run %s", run_id)


def _job_label(job: Any) -> str:
    if job["role"] == "merge":
        return "merge"
    return "job" if job["shard_index"] is None else f"shard {job['shard_index']}"
