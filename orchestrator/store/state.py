"""The orchestrator's state in SQLite (WAL mode): runs, their stages, computations, jobs,
attempts and events. Everything the scheduler decides is written here first, so an
orchestrator that dies and restarts picks up exactly where it was.

A *computation* is the work of producing one fingerprint's output; several runs' stages with the
same fingerprint (a sweep) attach to one computation instead of doing the work twice.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from orchestrator.store.artifacts import directory_problem

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    sweep_id TEXT,
    status TEXT NOT NULL,
    created REAL NOT NULL,
    updated REAL NOT NULL,
    config_yaml TEXT NOT NULL,
    point_json TEXT NOT NULL DEFAULT '{}',
    force_json TEXT NOT NULL DEFAULT '[]',
    error TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS run_stages (
    run_id TEXT NOT NULL REFERENCES runs(run_id),
    name TEXT NOT NULL,
    position INTEGER NOT NULL,
    kind TEXT NOT NULL,
    fingerprint TEXT NOT NULL,
    deps_json TEXT NOT NULL,
    node_json TEXT NOT NULL,
    status TEXT NOT NULL,
    cached INTEGER NOT NULL DEFAULT 0,
    comp_id TEXT,
    artifact TEXT,
    metrics_json TEXT NOT NULL DEFAULT '{}',
    error TEXT NOT NULL DEFAULT '',
    started REAL,
    finished REAL,
    PRIMARY KEY (run_id, name)
);
CREATE TABLE IF NOT EXISTS computations (
    comp_id TEXT PRIMARY KEY,
    fingerprint TEXT NOT NULL,
    kind TEXT NOT NULL,
    status TEXT NOT NULL,
    forced INTEGER NOT NULL DEFAULT 0,
    spec_json TEXT NOT NULL,
    artifact TEXT NOT NULL,
    metrics_json TEXT NOT NULL DEFAULT '{}',
    error TEXT NOT NULL DEFAULT '',
    created REAL NOT NULL,
    finished REAL
);
CREATE INDEX IF NOT EXISTS computations_fp ON computations(fingerprint, status);
CREATE TABLE IF NOT EXISTS jobs (
    job_id TEXT PRIMARY KEY,
    comp_id TEXT NOT NULL REFERENCES computations(comp_id),
    role TEXT NOT NULL,
    shard_index INTEGER,
    shard_json TEXT,
    status TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    max_attempts INTEGER NOT NULL,
    worker_id TEXT,
    slot INTEGER,
    leased_at REAL,
    finished_at REAL,
    output TEXT NOT NULL,
    metrics_json TEXT NOT NULL DEFAULT '{}',
    error TEXT NOT NULL DEFAULT '',
    created REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, created);
CREATE TABLE IF NOT EXISTS attempts (
    job_id TEXT NOT NULL REFERENCES jobs(job_id),
    attempt INTEGER NOT NULL,
    worker_id TEXT NOT NULL,
    started REAL NOT NULL,
    finished REAL,
    status TEXT NOT NULL,
    error TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (job_id, attempt)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id TEXT NOT NULL,
    ts REAL NOT NULL,
    type TEXT NOT NULL,
    stage TEXT,
    status TEXT NOT NULL,
    message TEXT NOT NULL DEFAULT ''
);
CREATE INDEX IF NOT EXISTS events_run ON events(run_id, id);
"""


class StateError(RuntimeError):
    """The state database cannot be opened where it was asked for."""


class StateDB:
    """A thin, thread-safe wrapper: one connection, one lock, explicit transactions."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        problem = directory_problem(self.path.parent)
        if problem:
            raise StateError(f"state directory: {problem}")
        self.conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=30)
        self.conn.row_factory = sqlite3.Row
        try:
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")
            self.conn.execute("PRAGMA foreign_keys=ON")
            self.conn.executescript(SCHEMA)
        except sqlite3.DatabaseError as e:  # not a database, or one this schema cannot extend
            self.conn.close()
            raise StateError(f"state database {self.path}: {e}; it is left as it is (move it away to start afresh)") from None
        self.lock = threading.RLock()
        self._depth = 0
        self._after_commit: list[Callable[[], None]] = []

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """Nested calls join the outer transaction; the outermost commits or rolls back."""
        with self.lock:
            outer = self._depth == 0
            if outer:
                self.conn.execute("BEGIN IMMEDIATE")
            self._depth += 1
            try:
                yield self.conn
            except BaseException:
                self._depth -= 1
                if outer:
                    self.conn.execute("ROLLBACK")
                    self._after_commit = []
                raise
            self._depth -= 1
            if outer:
                self.conn.execute("COMMIT")
                hooks, self._after_commit = self._after_commit, []
                for hook in hooks:
                    hook()

    def after_commit(self, hook: Callable[[], None]) -> None:
        """Run `hook` once the current transaction commits (at once outside a transaction), so
        notifications never announce state that a rollback or crash could still undo."""
        with self.lock:
            if self._depth == 0:
                hook()
            else:
                self._after_commit.append(hook)

    def query(self, sql: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self.lock:
            return self.conn.execute(sql, params).fetchall()

    def one(self, sql: str, params: tuple[Any, ...] = ()) -> sqlite3.Row | None:
        with self.lock:
            return self.conn.execute(sql, params).fetchone()

    def execute(self, sql: str, params: tuple[Any, ...] = ()) -> int:
        with self.transaction() as c:
            return c.execute(sql, params).rowcount

    def add_event(self, run_id: str, type_: str, status: str, stage: str | None = None, message: str = "") -> None:
        self.execute(
            "INSERT INTO events (run_id, ts, type, stage, status, message) VALUES (?,?,?,?,?,?)",
            (run_id, time.time(), type_, stage, status, message),
        )

    def close(self) -> None:
        with self.lock:
            self.conn.close()


def loads(text: str | None, default: Any = None) -> Any:
    return json.loads(text) if text else default


def dumps(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)
