"""The worker: a process that leases jobs from the orchestrator over zenoh and runs stages.

Each slot is a thread that asks `mail/orch/lease` for a job, runs it against local directories
(fetched from the artifact store), publishes the output atomically, and reports the result,
retrying until the orchestrator acknowledges it (the orchestrator may be restarting). The
worker's liveliness token is what tells the orchestrator it still holds its jobs.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import shutil
import signal
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh
from pydantic import BaseModel, ConfigDict, Field

import orchestrator
from orchestrator.bus.keys import Keys
from orchestrator.bus.messages import (
    Ack,
    BadMessage,
    JobSpec,
    JobState,
    LeaseReply,
    LeaseRequest,
    LogLine,
    Progress,
    ResultReport,
    WorkerInfo,
    WorkerJob,
    json_safe,
)
from orchestrator.bus.session import DEFAULT_ENDPOINT, ConnectStopped, open_session, undeclare_all
from orchestrator.store.artifacts import ArtifactStore, checkpoint_key
from workers.context import JobCancelled, MergeContext, StageContext
from workers.job_watch import JobWatch
from workers.stages import registry
from workers.stages.base import Shard

CHECKPOINT_FILE = "checkpoint.pt"

log = logging.getLogger("mail.worker")


class WorkerSettings(BaseModel):
    """How a worker runs: the single source of its defaults."""

    model_config = ConfigDict(extra="forbid")

    connect: list[str] = [DEFAULT_ENDPOINT]
    mode: str = Field("client", pattern="^(client|peer)$")
    artifacts: str | None = Field(None, description="artifact root as this host sees it; default: the orchestrator's")
    kinds: list[str] | None = Field(None, description="stage kinds to run; default: every registered kind")
    slots: int = Field(1, ge=1)
    prefix: str = "mail"
    worker_id: str | None = None
    zenoh_config: str | None = None
    lease_timeout_s: float = Field(15.0, gt=0, description="must exceed the orchestrator's lease_park_s")
    retry_interval_s: float = Field(0.5, gt=0)
    result_deadline_s: float = Field(900.0, gt=0, description="how long to keep reporting a result to an absent orchestrator")
    connect_wait_s: float = Field(300.0, ge=0, description="how long to wait for the orchestrator at start-up")
    progress_interval_s: float = Field(0.1, ge=0)
    torch_threads: int | None = Field(None, ge=1, description="torch intra-op threads of this process (default: "
                                                              "torch's own, every core); workers sharing a host "
                                                              "should split its cores, or their threads thrash")


def default_worker_id() -> str:
    host = "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in socket.gethostname())[:32] or "host"
    return f"{host}-{os.getpid()}-{uuid.uuid4().hex[:4]}"


class Worker:
    def __init__(self, settings: WorkerSettings):
        self.settings = settings
        self.keys = Keys(settings.prefix)
        self.worker_id = settings.worker_id or default_worker_id()
        self.kinds = sorted(settings.kinds) if settings.kinds is not None else registry.kinds()
        unknown = [k for k in self.kinds if k not in registry.kinds()]
        if unknown:
            raise ValueError(f"unknown stage kind(s) {', '.join(unknown)}; known: {', '.join(registry.kinds())}")
        self.code_versions = {k: registry.code_version(k) for k in self.kinds}
        self.stop_event = threading.Event()
        self._stores: dict[str, ArtifactStore] = {}
        self._session = None
        self._entities: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._warned: set[str] = set()
        self._running: dict[str, _Running] = {}
        self.jobs_done = 0

    # -- lifecycle -----------------------------------------------------------------------------

    def start(self) -> Worker:
        s = self.settings
        log.info("worker %s connecting to %s (waiting up to %.0f s)", self.worker_id, ", ".join(s.connect), s.connect_wait_s)
        self._session = open_session(s.mode, connect=s.connect, config_file=s.zenoh_config, wait_s=s.connect_wait_s,
                                     stop=self.stop_event)
        self._identity = WorkerInfo(worker_id=self.worker_id, host=socket.gethostname(), pid=os.getpid(),
                                    version=orchestrator.__version__, kinds=self.kinds,
                                    code_versions=self.code_versions, slots=s.slots, started=time.time())

        info_key = self.keys.worker_info(self.worker_id)

        def on_info(query):
            try:  # answer on our own key: replies to a wildcard query are consolidated by key
                query.reply(info_key, self.info().encode())
            finally:
                query.drop()

        self._entities = [
            self._session.declare_queryable(info_key, on_info),
            self._session.liveliness().declare_token(self.keys.worker(self.worker_id)),
        ]
        self._threads = [threading.Thread(target=self._slot_loop, args=(i,), name=f"slot-{i}", daemon=True)
                         for i in range(s.slots)]
        for t in self._threads:
            t.start()
        log.info("worker %s connected to %s with kinds %s", self.worker_id, ", ".join(s.connect), ", ".join(self.kinds))
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Running jobs are stopped and handed back (reported cancelled: the orchestrator leases
        them again), so a worker shut down mid-job costs one attempt, not a hang."""
        self.stop_event.set()
        for running in list(self._running.values()):
            running.watch.cancelled.set()
        for t in self._threads:
            t.join(timeout=timeout)
        undeclare_all(self._entities)
        if self._session is not None:
            self._session.close()
            self._session = None

    def info(self) -> WorkerInfo:
        """Who this worker is, and what it runs now (`mail-lfd workers`)."""
        jobs = [r.describe() for r in list(self._running.values())]
        return self._identity.model_copy(update={"jobs": jobs, "jobs_done": self.jobs_done})

    def __enter__(self) -> Worker:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # -- the lease loop ------------------------------------------------------------------------

    def _slot_loop(self, slot: int) -> None:
        request = LeaseRequest(worker_id=self.worker_id, slot=slot, kinds=self.kinds, code_versions=self.code_versions)
        while not self.stop_event.is_set():
            reply = self._ask(self.keys.lease, request.encode(), LeaseReply, self.settings.lease_timeout_s)
            if reply is None:
                self.stop_event.wait(self.settings.retry_interval_s)
                continue
            if reply.job is None:
                if reply.reason != "no job":
                    self._warn_once(reply.reason)
                    self.stop_event.wait(self.settings.retry_interval_s)
                continue
            self._execute(reply.job)

    def _ask(self, key: str, payload: bytes, model: type, timeout: float):
        """One query; the decoded reply, or None when nobody answered or the answer was bad."""
        try:
            for rep in self._session.get(key, payload=payload, timeout=timeout):
                if rep.ok is not None:
                    try:
                        return model.decode(rep.ok.payload.to_bytes())
                    except BadMessage as e:
                        log.warning("malformed reply on %s: %s", key, e)
                        return None
                try:
                    err = Ack.decode(rep.err.payload.to_bytes()).message
                except BadMessage:
                    err = "unreadable error reply"
                self._warn_once(f"orchestrator answered {key} with an error: {err}")
                return None
        except Exception as e:  # session closing under us during shutdown
            if not self.stop_event.is_set():
                log.warning("query %s failed: %s", key, e)
        return None

    def _warn_once(self, message: str) -> None:
        if message not in self._warned:
            self._warned.add(message)
            log.warning(message)

    # -- running one job -----------------------------------------------------------------------

    def _store(self, job: JobSpec) -> ArtifactStore:
        root = self.settings.artifacts or job.artifact_root
        if root not in self._stores:
            self._stores[root] = ArtifactStore(root)
        return self._stores[root]

    def _execute(self, job: JobSpec) -> None:
        shard_label = "merge" if job.role == "merge" else ("all" if job.shard is None else f"{job.shard.index:05d}")
        ask = functools.partial(self._ask, timeout=self.settings.lease_timeout_s)
        with JobWatch(self._session, self.keys, job, ask) as watch:
            self._run_watched(_Running(job, watch, shard_label))

    def _run_watched(self, running: _Running) -> None:
        job = running.job
        self._running[job.job_id] = running
        store = self._store(job)
        staging = None
        try:
            ctx, stage = self._context(store, running)
            staging = ctx.output_dir
            ctx.progress(0, None, force=True)
            metrics = stage.merge(ctx) if job.role == "merge" else stage.run(ctx)
            metrics = json_safe(metrics or {})
            ctx.check_cancelled()
            ctx.finish_progress()
            (staging / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True))
            store.publish(staging, job.output, {
                "kind": job.kind, "stage": job.stage, "fingerprint": job.fingerprint, "job_id": job.job_id,
                "attempt": job.attempt, "worker_id": self.worker_id, "code_version": self.code_versions[job.kind],
                "metrics": metrics, "created": time.time(),
            }, replace=job.replace)
            store.remove(checkpoint_key(job.output))
            result = ResultReport(job_id=job.job_id, attempt=job.attempt, worker_id=self.worker_id,
                                  status="succeeded", metrics=metrics)
        except JobCancelled as e:
            log.info("job %s cancelled: %s", job.job_id, e)
            result = ResultReport(job_id=job.job_id, attempt=job.attempt, worker_id=self.worker_id, status="cancelled")
        except Exception as e:
            log.error("job %s (%s %s) failed: %s: %s", job.job_id, job.stage, running.shard, type(e).__name__, e)
            result = ResultReport(job_id=job.job_id, attempt=job.attempt, worker_id=self.worker_id, status="failed",
                                  error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc()[-8000:])
        finally:
            self._running.pop(job.job_id, None)
        if staging is not None and staging.exists() and result.status != "succeeded":
            shutil.rmtree(staging, ignore_errors=True)
        self._report(result)
        self.jobs_done += 1

    def _context(self, store: ArtifactStore, running: _Running):
        job, watch = running.job, running.watch
        stage_cls = registry.get(job.kind)
        config = stage_cls.Config.model_validate(job.config)
        stage = stage_cls(config, seed=job.seed)
        inputs = {slot: [store.local_path(ref.location) for ref in refs] for slot, refs in job.inputs.items()}
        input_metrics = {slot: [ref.metrics for ref in refs] for slot, refs in job.inputs.items()}
        staging = store.staging_dir(job.output, f"{job.job_id}-{job.attempt}")
        common: dict[str, Any] = dict(
            config=config, seed=job.seed, run_id=job.run_id, stage=job.stage, job_id=job.job_id, output_dir=staging,
            inputs=inputs, input_metrics=input_metrics,
            shard=Shard(job.shard.index, job.shard.count, job.shard.params) if job.shard else None,
            publish_progress=self._progress_publisher(running),
            publish_log=self._log_publisher(running),
            cancelled=watch.cancelled, min_progress_interval_s=self.settings.progress_interval_s,
            save_checkpoint=lambda data: store.write_file(checkpoint_key(job.output), CHECKPOINT_FILE, data),
            load_checkpoint=lambda: store.read_file(checkpoint_key(job.output), CHECKPOINT_FILE),
        )
        if job.role == "merge":
            dirs = [store.local_path(loc) for loc in job.shard_locations]
            metrics = [(store.manifest(loc) or {}).get("metrics", {}) for loc in job.shard_locations]
            return MergeContext(**common, shard_dirs=dirs, shard_metrics=metrics), stage
        return StageContext(**common), stage

    def _progress_publisher(self, running: _Running) -> Callable[..., None]:
        watch, shard_label = running.watch, running.shard

        def publish(done: float, total: float | None, unit: str, metrics: dict[str, float]) -> None:
            running.done, running.total, running.unit = done, total, unit
            ts = time.time()  # one update, whichever run it reaches
            for run_id, stage in watch.targets:
                msg = Progress(run_id=run_id, stage=stage, shard=shard_label, worker_id=self.worker_id,
                               job_id=watch.job_id, done=done, total=total, unit=unit, metrics=metrics, ts=ts)
                # intermediate updates may be dropped under congestion; the final one may not
                congestion = zenoh.CongestionControl.BLOCK if msg.final else zenoh.CongestionControl.DROP
                self._session.put(self.keys.progress(run_id, stage, shard_label), msg.encode(), congestion_control=congestion)

        return publish

    def _log_publisher(self, running: _Running) -> Callable[[str, str], None]:
        watch, shard_label = running.watch, running.shard

        def publish(level: str, message: str) -> None:
            ts = time.time()
            for run_id, stage in watch.targets:
                msg = LogLine(run_id=run_id, stage=stage, shard=shard_label, worker_id=self.worker_id,
                              job_id=watch.job_id, level=level, message=message, ts=ts)
                self._session.put(self.keys.log(run_id, stage), msg.encode())

        return publish

    def _report(self, result: ResultReport) -> None:
        """Report until acknowledged: the orchestrator may be restarting right now."""
        deadline = time.monotonic() + self.settings.result_deadline_s
        while time.monotonic() < deadline:
            ack = self._ask(self.keys.result(result.job_id), result.encode(), Ack, self.settings.lease_timeout_s)
            if ack is not None:
                if not ack.ok:
                    log.warning("orchestrator refused result of %s: %s", result.job_id, ack.message)
                return
            if self.stop_event.wait(self.settings.retry_interval_s):
                return
        log.error("gave up reporting the result of %s after %.0f s", result.job_id, self.settings.result_deadline_s)


def worker_main(settings_json: str, prepare: Callable[[], None] | None = None, log_file: str | None = None) -> None:
    """Entry point of a worker process (started with `spawn`, never forked from a zenoh holder).
    `prepare` runs first, e.g. to register stage kinds that tests define."""
    from orchestrator.logs import setup_logging

    setup_logging(log_file=log_file)
    if prepare is not None:
        prepare()
    import workers.stages.builtin  # noqa: F401  (registers the built-in stage kinds)

    settings = WorkerSettings.model_validate_json(settings_json)
    if settings.torch_threads is not None:
        import torch

        torch.set_num_threads(settings.torch_threads)
    worker = Worker(settings)
    for sig in (signal.SIGTERM, signal.SIGINT):  # also ends a wait for the orchestrator at start-up
        signal.signal(sig, lambda *_: worker.stop_event.set())
    try:
        with worker:
            while not worker.stop_event.wait(0.5):
                pass
    except ConnectStopped as e:
        log.info("worker %s %s", worker.worker_id, e)


@dataclass
class _Running:
    """A job this worker runs now, with its last progress (for `info`)."""

    job: JobSpec
    watch: JobWatch
    shard: str
    started: float = field(default_factory=time.time)
    done: float = 0.0
    total: float | None = None
    unit: str = ""

    def describe(self) -> WorkerJob:
        targets = self.watch.targets
        run_id, stage = targets[0]
        return WorkerJob(job_id=self.job.job_id, kind=self.job.kind, attempt=self.job.attempt, run_id=run_id,
                         stage=stage, shard=self.shard, runs=len(targets), started=self.started, done=self.done,
                         total=self.total, unit=self.unit)
