"""Helpers for tests that start the service as real `mail-lfd` commands (separate processes,
possibly inside network namespaces), through `python -m tests.service.netproc`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from tests.service.harness import db_rows

REPO = str(Path(__file__).resolve().parents[2])


def command(*args: object) -> list[str]:
    return [sys.executable, "-m", "tests.service.netproc", *map(str, args)]


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "MAIL_LOG_LEVEL": "INFO", "PYTHONPATH": REPO}


def spawn(cmd: list[str], log: Path) -> subprocess.Popen:
    with open(log, "ab") as f:
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=REPO, env=env())


def text(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def write_json5(path: Path, value: dict) -> str:
    """A zenoh config file (JSON is valid JSON5), readable by its owner only: it may hold a secret."""
    path.write_text(json.dumps(value, indent=2))
    path.chmod(0o600)
    return str(path)


def lease_config(lease_ms: int, keep_alive: int = 4) -> dict:
    """zenoh's link lease: a link silent for `lease_ms` is closed (and the liveliness tokens that
    came over it are undeclared); keep-alives go out `keep_alive` times per lease."""
    return {"transport": {"link": {"tx": {"lease": lease_ms, "keep_alive": keep_alive}}}}




def stage_attempts(artifacts: Path, run_id: str, stage: str) -> list[tuple]:
    """(job_id, attempt, worker_id, status, started, finished) of a run's stage, oldest first."""
    return db_rows(artifacts, """
        SELECT a.job_id, a.attempt, a.worker_id, a.status, a.started, a.finished
        FROM attempts a JOIN jobs j ON j.job_id = a.job_id JOIN run_stages rs ON rs.comp_id = j.comp_id
        WHERE rs.run_id = ? AND rs.name = ? ORDER BY a.started""", (run_id, stage))


def run_status(artifacts: Path, run_id: str) -> str | None:
    rows = db_rows(artifacts, "SELECT status FROM runs WHERE run_id = ?", (run_id,))
    return rows[0][0] if rows else None


def stop(procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout)
