"""Key expressions of the bus (DESIGN.md), all under one configurable prefix."""

from __future__ import annotations

import re
from dataclasses import dataclass

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def chunk(value: str) -> str:
    """A value used as one key chunk must not carry wildcards or separators."""
    if not _CHUNK.match(value):
        raise ValueError(f"{value!r} cannot be a key chunk (letters, digits, '_', '.', '-' only)")
    return value


@dataclass(frozen=True)
class Keys:
    prefix: str = "mail"

    def worker(self, wid: str) -> str:
        return f"{self.prefix}/worker/{chunk(wid)}"

    @property
    def workers(self) -> str:
        return f"{self.prefix}/worker/*"

    def worker_info(self, wid: str) -> str:
        return f"{self.prefix}/worker/{chunk(wid)}/info"

    @property
    def workers_info(self) -> str:
        return f"{self.prefix}/worker/*/info"

    @property
    def submit(self) -> str:
        return f"{self.prefix}/orch/submit"

    @property
    def runs(self) -> str:
        return f"{self.prefix}/orch/runs"

    def run_status(self, run_id: str) -> str:
        return f"{self.prefix}/orch/runs/{chunk(run_id)}"

    @property
    def runs_any(self) -> str:
        return f"{self.prefix}/orch/runs/*"

    def cancel(self, run_id: str) -> str:
        return f"{self.prefix}/orch/cancel/{chunk(run_id)}"

    @property
    def cancel_any(self) -> str:
        return f"{self.prefix}/orch/cancel/*"

    def job(self, job_id: str) -> str:
        return f"{self.prefix}/orch/jobs/{chunk(job_id)}"

    @property
    def jobs_any(self) -> str:
        return f"{self.prefix}/orch/jobs/*"

    @property
    def lease(self) -> str:
        return f"{self.prefix}/orch/lease"

    def result(self, job_id: str) -> str:
        return f"{self.prefix}/orch/result/{chunk(job_id)}"

    @property
    def result_any(self) -> str:
        return f"{self.prefix}/orch/result/*"

    def event(self, run_id: str) -> str:
        return f"{self.prefix}/run/{chunk(run_id)}/event"

    def progress(self, run_id: str, stage: str, shard: str) -> str:
        return f"{self.prefix}/run/{chunk(run_id)}/progress/{chunk(stage)}/{chunk(shard)}"

    def progress_of_run(self, run_id: str) -> str:
        return f"{self.prefix}/run/{chunk(run_id)}/progress/**"

    def log(self, run_id: str, stage: str) -> str:
        return f"{self.prefix}/run/{chunk(run_id)}/log/{chunk(stage)}"

    def run_all(self, run_id: str) -> str:
        return f"{self.prefix}/run/{chunk(run_id)}/**"

    @property
    def every_run(self) -> str:
        return f"{self.prefix}/run/**"

    def last_chunk(self, key: str) -> str:
        return str(key).rsplit("/", 1)[-1]
