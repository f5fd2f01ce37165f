"""Talking to a running orchestrator: submit, status, cancel, and waiting on runs; and asking the
workers on the bus what they run.

The experiment file and everything it `extends` travel with the submission, so an orchestrator
on another host needs no copy of the configs directory.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from orchestrator.bus.keys import Keys
from orchestrator.bus.messages import (
    Ack,
    BadMessage,
    Message,
    RunEvent,
    RunList,
    RunStatus,
    SubmitReply,
    SubmitRequest,
    WorkerInfo,
)
from orchestrator.bus.session import OrchestratorUnreachable
from orchestrator.config import collect_sources

__all__ = ["Client", "OrchestratorRefused", "OrchestratorUnreachable"]


class OrchestratorRefused(RuntimeError):
    """The orchestrator answered with an error: an unknown run, a submission it rejects."""


class Client:
    def __init__(self, session: Any, prefix: str = "mail", timeout_s: float = 10.0):
        self.session = session
        self.keys = Keys(prefix)
        self.timeout_s = timeout_s

    def _ask(self, key: str, model: type[Message], payload: bytes | None = None) -> Any:
        for rep in self.session.get(key, payload=payload, timeout=self.timeout_s):
            if rep.ok is not None:
                return model.decode(rep.ok.payload.to_bytes())
            try:
                message = Ack.decode(rep.err.payload.to_bytes()).message
            except BadMessage:
                message = "unreadable error reply"
            raise OrchestratorRefused(message)
        raise OrchestratorUnreachable(f"no orchestrator answered on {key} within {self.timeout_s:.0f} s")

    def submit(self, path: str, overrides: Sequence[str] = (), sweeps: Sequence[str] = (),
               only: Sequence[str] = (), force: Sequence[str] = ()) -> SubmitReply:
        main, files = collect_sources(path)
        req = SubmitRequest(main=str(path), files=files, overrides=list(overrides), sweeps=list(sweeps),
                            only=list(only), force=list(force))
        return self._ask(self.keys.submit, SubmitReply, req.encode())

    def status(self, run_id: str) -> RunStatus:
        return self._ask(self.keys.run_status(run_id), RunStatus)

    def runs(self) -> RunList:
        return self._ask(self.keys.runs, RunList)

    def cancel(self, run_id: str) -> Ack:
        return self._ask(self.keys.cancel(run_id), Ack)

    def workers(self, timeout_s: float = 2.0) -> list[WorkerInfo]:
        """Every worker on the bus that answers within ``timeout_s``, by id: who it is and what
        it runs now. Workers answer for themselves, so this needs no orchestrator; an answer that
        does not validate is left out."""
        infos = {}
        for rep in self.session.get(self.keys.workers_info, target=zenoh.QueryTarget.ALL, timeout=timeout_s):
            if rep.ok is None:
                continue
            try:
                info = WorkerInfo.decode(rep.ok.payload.to_bytes())
            except BadMessage:
                continue
            infos[info.worker_id] = info
        return [infos[w] for w in sorted(infos)]

    def wait(self, run_ids: Sequence[str], timeout_s: float | None = None,
             on_event: Callable[[RunEvent], None] | None = None, poll_s: float = 2.0) -> dict[str, RunStatus]:
        """Until every run is terminal. Events wake the wait early; status polls make it robust
        to a missed event or an orchestrator restart."""
        wake = threading.Event()

        def handler(sample):
            try:
                ev = RunEvent.decode(sample.payload.to_bytes())
            except BadMessage:
                return
            if on_event is not None:
                on_event(ev)
            if ev.type == "run":
                wake.set()

        subs = [self.session.declare_subscriber(self.keys.event(r), handler) for r in run_ids]
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        try:
            while True:
                statuses = {}
                for r in run_ids:
                    try:
                        statuses[r] = self.status(r)
                    except OrchestratorUnreachable:
                        pass
                if len(statuses) == len(run_ids) and all(s.status != "running" for s in statuses.values()):
                    return statuses
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"runs still running after {timeout_s} s: "
                                       + ", ".join(r for r in run_ids if statuses.get(r) is None or statuses[r].status == "running"))
                wake.wait(poll_s)
                wake.clear()
        finally:
            for s in subs:
                s.undeclare()
