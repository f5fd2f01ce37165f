"""A real service on a loopback bus for tests: orchestrator, spawned worker processes, a client."""

from __future__ import annotations

import multiprocessing as mp
import signal
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path

from orchestrator.bus.session import open_session
from orchestrator.client import Client
from orchestrator.service import Orchestrator, OrchestratorSettings
from workers.runtime import WorkerSettings, worker_main

from tests.service import stages

SPAWN = mp.get_context("spawn")


def wait_for(predicate: Callable[[], object], timeout: float = 30.0, interval: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def spawn_worker(endpoint: str, log_file: Path | None = None, **settings) -> mp.Process:
    ws = WorkerSettings(connect=[endpoint], retry_interval_s=0.2, **settings)
    p = SPAWN.Process(target=worker_main, args=(ws.model_dump_json(), stages.register_all, str(log_file) if log_file else None),
                      daemon=True)
    p.start()
    return p


def orchestrator_main(settings_json: str) -> None:
    """A whole orchestrator in its own process, so a test can SIGKILL it."""
    from orchestrator.logs import setup_logging

    setup_logging()
    orch = Orchestrator(OrchestratorSettings.model_validate_json(settings_json))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with orch:
        done.wait()


def spawn_orchestrator(settings: OrchestratorSettings) -> mp.Process:
    p = SPAWN.Process(target=orchestrator_main, args=(settings.model_dump_json(),), daemon=True)
    p.start()
    return p


def stop_process(p: mp.Process, timeout: float = 10.0) -> None:
    if p.is_alive():
        p.terminate()
        p.join(timeout)
    if p.is_alive():
        p.kill()
        p.join(timeout)


class Bus:
    """The client side of a test: a session that talks to the orchestrator, and its workers."""

    def __init__(self, endpoint: str, artifacts: Path, log_dir: Path):
        self.endpoint = endpoint
        self.artifacts = artifacts
        self.log_dir = log_dir
        self.session = open_session("client", connect=[endpoint], wait_s=30)
        self.client = Client(self.session, timeout_s=10.0)
        self.workers: list[mp.Process] = []

    def worker(self, **settings) -> mp.Process:
        p = spawn_worker(self.endpoint, log_file=self.log_dir / f"worker-{len(self.workers)}.log", **settings)
        self.workers.append(p)
        return p

    def close(self) -> None:
        for p in self.workers:
            stop_process(p)
        self.session.close()


def orchestrator_settings(endpoint: str, artifacts: Path, **extra) -> OrchestratorSettings:
    return OrchestratorSettings(artifacts=str(artifacts), listen=[endpoint], lease_park_s=1.0, recovery_grace_s=1.5, **extra)


def db_rows(artifacts: Path, sql: str, params: tuple = ()) -> list[tuple]:
    """Rows of the orchestrator's SQLite state under an artifact root (none before it exists)."""
    path = artifacts / "state" / "orchestrator.sqlite"
    if not path.exists():
        return []
    con = sqlite3.connect(path, timeout=5)
    try:
        return con.execute(sql, params).fetchall()
    finally:
        con.close()
