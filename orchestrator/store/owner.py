"""One orchestrator per state database.

The orchestrator owns its SQLite state: on start it hands the jobs that workers it cannot see
hold back to the queue (they were leased before a restart), and it leases every pending job to
its own workers. A second orchestrator on the same database would do both to the first one's
work: requeue jobs that the first one's workers are running (spending their attempts) and lease
the first one's runs to its own workers. So an orchestrator holds an exclusive lock on a file
next to the database for as long as it runs. The kernel releases the lock when the process
dies however it dies, so a restart after a crash is never refused; readers of the database
(``mail-lfd status`` without an orchestrator) take no lock.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import IO

from orchestrator.store.artifacts import directory_problem
from orchestrator.store.state import StateError

LOCK_NAME = "orchestrator.lock"


class StateOwner:
    """The exclusive lock on a state directory, taken at construction; ``release`` gives it up.
    The lock file says who holds it, for the refusal a second orchestrator prints."""

    def __init__(self, state_dir: str | Path, listen: list[str]):
        self.path = Path(state_dir) / LOCK_NAME
        problem = directory_problem(self.path.parent)
        if problem:
            raise StateError(f"state directory: {problem}")
        try:
            self._file: IO[str] | None = open(self.path, "a+", encoding="utf-8")
        except OSError as e:
            raise StateError(f"state directory: cannot open {self.path} ({e.strerror})") from None
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _describe(self._file)
            self._file.close()
            self._file = None
            raise StateError(
                f"state directory {self.path.parent} is in use by another orchestrator ({holder}): submit to it "
                f"(mail-lfd submit FILE --connect ENDPOINT), wait for it to finish, or give this one other "
                f"--artifacts (or --state-dir)") from None
        self._file.seek(0)
        self._file.truncate()
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(), "listen": listen}, self._file)
        self._file.flush()

    def release(self) -> None:
        if self._file is not None:
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None


def _describe(file: IO[str]) -> str:
    """Who the lock file says holds it (its holder wrote it after taking the lock)."""
    file.seek(0)
    try:
        info = json.loads(file.read())
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(info["since"])))
        return f"pid {int(info['pid'])} on {info['host']}, since {since}, listening on {', '.join(map(str, info['listen']))}"
    except (ValueError, KeyError, TypeError):  # written by nothing we know, or mid-write
        return "its lock file says nothing readable"
