"""What a worker follows of the job it runs: whether the job is still its to run, and which runs
its progress and log lines go to.

A computation can be attached to several runs; a lease names the oldest live one, and the worker
listens on that run's event key. A job event ``cancelled`` for this job stops it: the orchestrator
sends one only when no live run needs the job any more, so a run that ends while another shares
the job does not stop it. The job's progress and log lines go to every live run attached, so
whoever watches any of them sees the job go on. The worker asks ``mail/orch/jobs/<job>`` which
runs those are once it has subscribed, again when one of them ends, and again when the
orchestrator says (job event ``shared``) that another run has attached; it follows the events of
every run it has been told of.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from orchestrator.bus.keys import Keys
from orchestrator.bus.messages import BadMessage, JobSpec, JobState, RunEvent

#: A run in either state has ended; a job it shared may go on for another.
RUN_ENDED = ("cancelled", "failed")

#: ``ask(key, payload, model)``: one query's decoded reply, or None.
Ask = Callable[[str, bytes, type], Any]


class JobWatch:
    def __init__(self, session: Any, keys: Keys, job: JobSpec, ask: Ask):
        self._session = session
        self._keys = keys
        self._job = job
        self._ask = ask
        self.cancelled = threading.Event()
        self._lock = threading.Lock()
        #: One query at a time, so an older answer never replaces a newer one.
        self._checking = threading.Lock()
        self._targets: tuple[tuple[str, str], ...] = ((job.run_id, job.stage),)
        self._subscribers: dict[str, Any] = {}
        self._closed = False

    @property
    def job_id(self) -> str:
        return self._job.job_id

    @property
    def targets(self) -> tuple[tuple[str, str], ...]:
        """The runs, each with the job's stage there, that its progress and log lines go to now."""
        with self._lock:
            return self._targets

    def __enter__(self) -> JobWatch:
        self._follow(self._job.run_id)
        # A job cancelled between the lease and the subscription above told nobody. The query goes
        # out after the subscription on the same link, so a later event reaches the subscriber and
        # an earlier one is in the answer (the orchestrator publishes events after committing them).
        self._check()
        return self

    def __exit__(self, *exc: Any) -> None:
        with self._lock:
            self._closed = True
            subscribers, self._subscribers = list(self._subscribers.values()), {}
        for s in subscribers:
            s.undeclare()

    def _follow(self, run_id: str) -> None:
        with self._lock:
            if not self._closed and run_id not in self._subscribers:
                self._subscribers[run_id] = self._session.declare_subscriber(self._keys.event(run_id), self._on_event)

    def _on_event(self, sample: Any) -> None:
        try:
            ev = RunEvent.decode(sample.payload.to_bytes())
        except BadMessage:
            return
        mine = ev.type == "job" and ev.job_id == self._job.job_id
        if mine and ev.status == "cancelled":
            self.cancelled.set()
        elif (mine and ev.status == "shared") or (
                ev.type == "run" and ev.status in RUN_ENDED and any(ev.run_id == run for run, _ in self.targets)):
            # not from zenoh's callback thread: a query there would wait on the thread that answers it
            threading.Thread(target=self._check, name=f"watch-{self._job.job_id}", daemon=True).start()

    def _check(self) -> None:
        """A job no longer leased to this attempt (cancelled, or leased again because this worker
        was taken for lost) is stopped; one that reports to other runs now follows them."""
        with self._checking:
            self._apply(self._ask(self._keys.job(self._job.job_id), b"", JobState))

    def _apply(self, state: JobState | None) -> None:
        if state is None:
            return
        if state.status != "leased" or state.attempt != self._job.attempt:
            self.cancelled.set()
            return
        if not state.targets:  # no live run left: the cancellation is on its way; report where we did
            return
        with self._lock:
            self._targets = tuple((t.run_id, t.stage) for t in state.targets)
        for t in state.targets:
            self._follow(t.run_id)
