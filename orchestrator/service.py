"""The orchestrator service: the scheduler behind zenoh queryables.

Workers pull: a lease query that finds no job is parked (long poll) until a job appears or
`lease_park_s` passes, so dispatch is immediate without busy polling. Liveliness tokens say which
workers exist; a token that disappears hands its jobs back to the queue. A worker's first lease
query can overtake its token on the bus, so a query from a worker without one is parked too,
and only told that its token is missing when none has come by the time the park ends.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from orchestrator.bus.keys import Keys
from orchestrator.bus.messages import (
    Ack,
    BadMessage,
    LeaseReply,
    LeaseRequest,
    Message,
    ResultReport,
    RunEvent,
    SubmitReply,
    SubmitRequest,
)
from orchestrator.bus.session import DEFAULT_ENDPOINT, open_session, undeclare_all
from orchestrator.config import BundleReader, ConfigError, resolve
from orchestrator.plan import PlanError
from orchestrator.scheduler import Scheduler
from orchestrator.store.artifacts import ArtifactStore
from orchestrator.store.owner import StateOwner
from orchestrator.store.state import StateDB

log = logging.getLogger("mail.orchestrator")


class OrchestratorSettings(BaseModel):
    """How the service runs (not what it computes): the single source of its defaults."""

    model_config = ConfigDict(extra="forbid")

    artifacts: str = "./artifacts"
    state_dir: str | None = Field(None, description="SQLite state directory; default <artifacts>/state when local")
    listen: list[str] = [DEFAULT_ENDPOINT]
    connect: list[str] = []
    prefix: str = "mail"
    zenoh_config: str | None = Field(None, description="zenoh JSON5 config file (TLS, authentication)")
    lease_park_s: float = Field(5.0, gt=0, description="how long a lease query waits for a job")
    recovery_grace_s: float = Field(3.0, ge=0, description="after a restart, how long workers have to reappear")


@dataclass
class _Parked:
    query: Any
    request: LeaseRequest
    deadline: float


class Orchestrator:
    def __init__(self, settings: OrchestratorSettings):
        self.settings = settings
        self.keys = Keys(settings.prefix)
        self.store = ArtifactStore(settings.artifacts)
        state_dir = settings.state_dir
        if state_dir is None:
            if not self.store.is_local:
                raise ValueError("a remote artifact root needs an explicit --state-dir for the SQLite state")
            state_dir = str(self.store.local_root() / "state")
        self.owner = StateOwner(state_dir, settings.listen)
        try:
            self.db = StateDB(Path(state_dir) / "orchestrator.sqlite")
        except BaseException:
            self.owner.release()
            raise
        self.scheduler = Scheduler(self.db, self.store, on_event=self._publish_event, on_jobs_available=self._wake)
        self._alive: set[str] = set()
        self._parked: list[_Parked] = []
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._session = None
        self._entities: list[Any] = []
        self._threads: list[threading.Thread] = []

    # -- lifecycle -----------------------------------------------------------------------------

    def start(self) -> Orchestrator:
        s = self.settings
        self._session = open_session("router", s.listen, s.connect, s.zenoh_config)
        k = self.keys
        self._entities = [
            self._session.liveliness().declare_subscriber(k.workers, self._on_liveliness, history=True),
            self._session.declare_queryable(k.submit, self._guard(self._on_submit)),
            self._session.declare_queryable(k.runs, self._guard(self._on_runs)),
            self._session.declare_queryable(k.runs_any, self._guard(self._on_run_status)),
            self._session.declare_queryable(k.cancel_any, self._guard(self._on_cancel)),
            self._session.declare_queryable(k.jobs_any, self._guard(self._on_job_state)),
            self._session.declare_queryable(k.lease, self._guard(self._on_lease)),
            self._session.declare_queryable(k.result_any, self._guard(self._on_result)),
        ]
        self._threads = [threading.Thread(target=self._dispatch_loop, name="lease-dispatch", daemon=True),
                         threading.Thread(target=self._recover_after_grace, name="recovery", daemon=True)]
        for t in self._threads:
            t.start()
        log.info("orchestrator listening on %s, artifacts %s, state %s", ", ".join(s.listen), self.store.root, self.db.path)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        for t in self._threads:
            t.join(timeout=5)
        with self._cv:
            parked, self._parked = self._parked, []
        for p in parked:
            _reply(p.query, LeaseReply(reason="orchestrator shutting down"))
        undeclare_all(self._entities)
        if self._session is not None:
            self._session.close()
            self._session = None
        self.db.close()
        self.owner.release()

    def __enter__(self) -> Orchestrator:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    @property
    def session(self):
        return self._session

    # -- callbacks -----------------------------------------------------------------------------

    def _guard(self, handler):
        """Whatever a handler raises is answered as an error reply and logged, never propagated
        into zenoh's callback thread."""

        def wrapped(query):
            try:
                handler(query)
            except BadMessage as e:
                log.warning("rejected malformed message on %s: %s", query.key_expr, e)
                _reply_err(query, f"malformed message: {e}")
            except Exception as e:
                log.exception("handler for %s failed", query.key_expr)
                _reply_err(query, f"orchestrator error: {type(e).__name__}: {e}")

        return wrapped

    def _on_liveliness(self, sample) -> None:
        wid = self.keys.last_chunk(str(sample.key_expr))
        if str(sample.kind).endswith("PUT"):
            with self._cv:
                self._alive.add(wid)
            log.info("worker %s joined", wid)
            self._wake()
        else:
            with self._cv:
                self._alive.discard(wid)
                gone = [p for p in self._parked if p.request.worker_id == wid]
                self._parked = [p for p in self._parked if p.request.worker_id != wid]
            for p in gone:
                p.query.drop()
            n = self.scheduler.worker_lost(wid)
            log.log(logging.WARNING if n else logging.INFO, "worker %s left; %d job(s) leased again", wid, n)

    def _on_submit(self, query) -> None:
        req = SubmitRequest.decode(_payload(query))
        try:
            resolved = resolve(req.main, overrides=req.overrides, sweeps=req.sweeps, reader=BundleReader(req.files))
            run_ids, sweep_id = self.scheduler.submit(resolved, only=req.only, force=req.force)
            reply = SubmitReply(ok=True, run_ids=run_ids, sweep_id=sweep_id)
        except (ConfigError, PlanError) as e:
            reply = SubmitReply(ok=False, error=str(e))
        _reply(query, reply)

    def _on_runs(self, query) -> None:
        _reply(query, self.scheduler.list_runs())

    def _on_run_status(self, query) -> None:
        self._reply_lookup(query, "run", self.scheduler.run_status)

    def _on_job_state(self, query) -> None:
        self._reply_lookup(query, "job", self.scheduler.job_state)

    def _reply_lookup(self, query, what: str, lookup) -> None:
        """Answer a query on ``.../<id>`` with ``lookup(id)``, or an error naming what is missing."""
        name = self.keys.last_chunk(str(query.key_expr))
        found = lookup(name)
        if found is None:
            _reply_err(query, f"no {what} {name}")
        else:
            _reply(query, found)

    def _on_cancel(self, query) -> None:
        _reply(query, self.scheduler.cancel(self.keys.last_chunk(str(query.key_expr))))

    def _on_result(self, query) -> None:
        rep = ResultReport.decode(_payload(query))
        if self.keys.last_chunk(str(query.key_expr)) != rep.job_id:
            raise BadMessage("ResultReport: job_id does not match the key expression")
        ack = self.scheduler.result(rep)
        if rep.status == "failed":
            log.error("job %s failed on %s: %s", rep.job_id, rep.worker_id, rep.error)
        _reply(query, ack)

    def _on_lease(self, query) -> None:
        try:
            req = LeaseRequest.decode(_payload(query))
        except BadMessage as e:
            log.warning("rejected malformed lease request: %s", e)
            _reply_err(query, f"malformed message: {e}")
            return
        with self._cv:
            alive = req.worker_id in self._alive
        if alive:
            reply = self.scheduler.lease(req)
            if reply.job is not None or reply.reason != "no job":
                _reply(query, reply)
                return
        with self._cv:
            self._parked.append(_Parked(query, req, time.monotonic() + self.settings.lease_park_s))
            self._cv.notify_all()

    # -- parked leases -------------------------------------------------------------------------

    def _wake(self) -> None:
        with self._cv:
            self._cv.notify_all()

    def _dispatch_loop(self) -> None:
        while not self._stop.is_set():
            with self._cv:
                now = time.monotonic()
                expired = [p for p in self._parked if p.deadline <= now]
                waiting = [p for p in self._parked if p.deadline > now]
                self._parked = waiting
                alive = set(self._alive)
            for p in expired:
                wid = p.request.worker_id
                reason = "no job" if wid in alive else f"worker {wid} has no liveliness token on this bus"
                _reply(p.query, LeaseReply(reason=reason))
            served = []
            if waiting and self.scheduler.has_pending():
                for p in waiting:
                    if p.request.worker_id not in alive:
                        continue  # its token may still be on its way: it waits for it until its deadline
                    try:
                        reply = self.scheduler.lease(p.request)
                    except Exception:
                        log.exception("lease for a parked request failed")
                        reply = LeaseReply(reason="orchestrator error")
                    if reply.job is not None or reply.reason != "no job":
                        _reply(p.query, reply)
                        served.append(p)
            with self._cv:
                self._parked = [p for p in self._parked if p not in served]
                if self._stop.is_set():
                    break
                timeout = min((p.deadline for p in self._parked), default=time.monotonic() + 1.0) - time.monotonic()
                if not served:
                    self._cv.wait(timeout=max(0.01, min(timeout, 1.0)))

    def _recover_after_grace(self) -> None:
        if self._stop.wait(self.settings.recovery_grace_s):
            return
        with self._cv:
            alive = set(self._alive)
        self.scheduler.recover(alive)

    # -- events --------------------------------------------------------------------------------

    def _publish_event(self, event: RunEvent) -> None:
        if self._session is not None:
            try:
                self._session.put(self.keys.event(event.run_id), event.encode())
            except Exception:
                log.exception("could not publish %s", event)


def _payload(query) -> bytes | None:
    return query.payload.to_bytes() if query.payload is not None else None


def _reply(query, message: Message) -> None:
    try:
        query.reply(query.key_expr, message.encode())
    finally:
        query.drop()


def _reply_err(query, text: str) -> None:
    """Also called after a handler failed half-way, when the query may already be answered."""
    try:
        query.reply_err(Ack(ok=False, message=text).encode())
        query.drop()
    except Exception:
        log.debug("could not send error reply %r (query already answered)", text)
