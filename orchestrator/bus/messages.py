"""Every message that crosses the bus, as pydantic models.

Whatever arrives is untrusted: `decode` validates it, and a malformed message becomes a
`BadMessage` that the receiver logs and answers, never an exception that kills a callback.
"""

from __future__ import annotations

import json
import time
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

#: Generous upper bound on one message; an experiment bundle is a few kB.
MAX_MESSAGE_BYTES = 8 * 1024 * 1024
#: The most live runs one job reports to: a worker follows each one's events and publishes its
#: progress to each, so a message naming more is refused rather than obeyed.
MAX_JOB_TARGETS = 1024

IDENTIFIER = r"^[A-Za-z0-9_.\-]{1,128}$"
Identifier = Field(pattern=IDENTIFIER)

M = TypeVar("M", bound="Message")


class BadMessage(ValueError):
    """A message that failed validation; `str()` says why, in one line."""


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid")

    def encode(self) -> bytes:
        return self.model_dump_json().encode()

    @classmethod
    def decode(cls: type[M], payload: bytes | bytearray | memoryview | None) -> M:
        if payload is None:
            raise BadMessage(f"{cls.__name__}: empty payload")
        raw = bytes(payload)
        if len(raw) > MAX_MESSAGE_BYTES:
            raise BadMessage(f"{cls.__name__}: {len(raw)} bytes exceeds the {MAX_MESSAGE_BYTES}-byte limit")
        try:
            return cls.model_validate_json(raw)
        except ValidationError as e:
            first = e.errors()[0]
            where = ".".join(str(p) for p in first["loc"]) or "(message)"
            raise BadMessage(f"{cls.__name__}: {where}: {first['msg']} ({e.error_count()} error(s))") from None


class WorkerJob(Message):
    """A job a worker runs now, and how far it got (its last progress update)."""

    job_id: str = Identifier
    kind: str
    attempt: int = Field(ge=1)
    run_id: str = Identifier
    stage: str = Identifier
    shard: str
    runs: int = Field(1, ge=1, description="live runs its progress goes to (the first is run_id)")
    started: float
    done: float = 0.0
    total: float | None = None
    unit: str = ""


class WorkerInfo(Message):
    worker_id: str = Identifier
    host: str
    pid: int
    version: str
    kinds: list[str]
    code_versions: dict[str, str]
    slots: int = Field(ge=1)
    started: float
    jobs: list[WorkerJob] = []
    jobs_done: int = Field(0, ge=0)


class LeaseRequest(Message):
    worker_id: str = Identifier
    slot: int = Field(ge=0)
    kinds: list[str]
    code_versions: dict[str, str]


class InputRef(Message):
    stage: str
    kind: str
    fingerprint: str
    location: str
    metrics: dict[str, Any] = {}


class ShardSpec(Message):
    index: int = Field(ge=0)
    count: int = Field(ge=1)
    params: dict[str, Any] = {}


class JobSpec(Message):
    job_id: str = Identifier
    attempt: int = Field(ge=1)
    run_id: str = Identifier
    stage: str = Identifier
    kind: str
    role: Literal["run", "merge"]
    fingerprint: str
    seed: int
    config: dict[str, Any]
    inputs: dict[str, list[InputRef]]
    shard: ShardSpec | None = None
    shard_locations: list[str] = []
    output: str
    artifact_root: str
    replace: bool = False


class LeaseReply(Message):
    job: JobSpec | None = None
    reason: str = ""


class ResultReport(Message):
    job_id: str = Identifier
    attempt: int = Field(ge=1)
    worker_id: str = Identifier
    status: Literal["succeeded", "failed", "cancelled"]
    metrics: dict[str, Any] = {}
    error: str = ""
    traceback: str = ""


class Ack(Message):
    ok: bool
    message: str = ""


class SubmitRequest(Message):
    main: str
    files: dict[str, str]
    overrides: list[str] = []
    sweeps: list[str] = []
    only: list[str] = []
    force: list[str] = []


class SubmitReply(Message):
    ok: bool
    run_ids: list[str] = []
    sweep_id: str | None = None
    error: str = ""


class StageStatus(Message):
    name: str
    kind: str
    status: str
    fingerprint: str
    cached: bool
    artifact: str | None = None
    error: str = ""
    jobs_total: int = 0
    jobs_done: int = 0
    metrics: dict[str, Any] = {}
    duration_s: float | None = None


class RunStatus(Message):
    run_id: str
    name: str
    status: str
    sweep_id: str | None = None
    created: float
    error: str = ""
    stages: list[StageStatus] = []


class RunList(Message):
    runs: list[RunStatus]


class JobTarget(Message):
    """A live run a job's progress and log lines go to, and the job's stage there."""

    run_id: str = Identifier
    stage: str = Identifier


class JobState(Message):
    """Where a job stands, and every live run attached to its computation, oldest first: its
    progress goes to each of them (none when no live run is left). A job no longer leased to a
    worker's attempt (cancelled, or leased again) is not that worker's to run."""

    job_id: str = Identifier
    status: Literal["pending", "waiting", "leased", "succeeded", "failed", "cancelled"]
    attempt: int = Field(ge=0)
    targets: list[JobTarget] = Field(default_factory=list, max_length=MAX_JOB_TARGETS)


class RunEvent(Message):
    run_id: str
    ts: float = Field(default_factory=time.time)
    type: Literal["run", "stage", "job"]
    status: str
    stage: str | None = None
    job_id: str | None = None
    message: str = ""
    cached: bool = False


def is_final(done: float, total: float | None) -> bool:
    """Whether a progress update is the job's last (a stage's first one, sent before it knows
    its total, is not): the one update a worker never lets congestion drop."""
    return total is not None and done >= total


class Progress(Message):
    run_id: str
    stage: str
    shard: str
    worker_id: str
    #: The same update goes to every live run sharing the job; a view of several runs shows it once.
    job_id: str | None = None
    done: float
    total: float | None = None
    unit: str = ""
    metrics: dict[str, float] = {}
    ts: float = Field(default_factory=time.time)

    @property
    def final(self) -> bool:
        return is_final(self.done, self.total)


class LogLine(Message):
    run_id: str
    stage: str
    shard: str
    worker_id: str
    job_id: str | None = None
    level: str = "info"
    message: str
    ts: float = Field(default_factory=time.time)


def json_safe(value: Any) -> Any:
    """Metrics must survive JSON; numpy scalars and the like are converted, the rest stringified."""
    return json.loads(json.dumps(value, default=_coerce))


def _coerce(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "item"):
        return obj.item()
    return str(obj)
