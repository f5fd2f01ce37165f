"""What a worker follows of the job it runs: whether the job is still its to run, and which run
its progress and log lines go to.

A computation can be attached to several runs; a lease names the oldest live one, and the worker
listens on that run's event key. A job event ``cancelled`` for this job stops it: the orchestrator
sends one only when no live run needs the job any more, so a run that ends while another shares
the job does not stop it. When the followed run ends, the worker asks ``mail/orch/jobs/<job>``
which live run the job reports to now, follows that run's events as well, and moves its progress
and log lines there, so whoever watches the run still sharing the job sees it go on.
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
        self._run_id, self._stage = job.run_id, job.stage
        self._subscribers: list[Any] = []
        self._closed = False

    @property
    def target(self) -> tuple[str, str]:
        """The run and stage the job's progress and log lines go to now."""
        with self._lock:
            return self._run_id, self._stage

    def __enter__(self) -> JobWatch:
        self._follow(self._run_id)
        # A job cancelled between the lease and the subscription above told nobody. The query goes
        # out after the subscription on the same link, so a later event reaches the subscriber and
        # an earlier one is in the answer (the orchestrator publishes events after committing them).
        self._check()
        return self

    def __exit__(self, *exc: Any) -> None:
        with self._lock:
            self._closed = True
            subscribers, self._subscribers = self._subscribers, []
        for s in subscribers:
            s.undeclare()

    def _follow(self, run_id: str) -> None:
        with self._lock:
            if not self._closed:
                self._subscribers.append(self._session.declare_subscriber(self._keys.event(run_id), self._on_event))

    def _on_event(self, sample: Any) -> None:
        try:
            ev = RunEvent.decode(sample.payload.to_bytes())
        except BadMessage:
            return
        if ev.type == "job" and ev.job_id == self._job.job_id and ev.status == "cancelled":
            self.cancelled.set()
        elif ev.type == "run" and ev.status in RUN_ENDED and ev.run_id == self.target[0]:
            # not from zenoh's callback thread: a query there would wait on the thread that answers it
            threading.Thread(target=self._check, name=f"watch-{self._job.job_id}", daemon=True).start()

    def _check(self) -> None:
        """A job no longer leased to this attempt (cancelled, or leased again because this worker
        was taken for lost) is stopped; one that reports to another run now follows it."""
        state = self._ask(self._keys.job(self._job.job_id), b"", JobState)
        if state is None:
            return
        if state.status != "leased" or state.attempt != self._job.attempt:
            self.cancelled.set()
            return
        if state.run_id is not None and state.stage is not None and state.run_id != self.target[0]:
            with self._lock:
                self._run_id, self._stage = state.run_id, state.stage
            self._follow(state.run_id)
