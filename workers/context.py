"""What a stage sees while it runs: its config, local input directories, a staging output
directory, and ways to report progress and logs and to notice cancellation."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orchestrator.bus.messages import is_final
from workers.stages.base import Shard, StageConfig

log = logging.getLogger("mail.stage")
_LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}


class JobCancelled(Exception):
    """Raised inside a stage when its run was cancelled; the runtime reports it, not a failure."""


@dataclass
class StageContext:
    config: StageConfig
    seed: int
    run_id: str
    stage: str
    job_id: str
    output_dir: Path
    inputs: dict[str, list[Path]]
    input_metrics: dict[str, list[dict[str, Any]]]
    shard: Shard | None = None
    publish_progress: Callable[[float, float | None, str, dict[str, float]], None] = lambda *a: None
    publish_log: Callable[[str, str], None] = lambda level, msg: None
    #: Resumable state of a long job: saved atomically where a retry of the same job (on any
    #: worker) finds it; the runtime removes it once the job's output is published.
    save_checkpoint: Callable[[bytes], None] = lambda data: None
    load_checkpoint: Callable[[], bytes | None] = lambda: None
    cancelled: threading.Event = field(default_factory=threading.Event)
    min_progress_interval_s: float = 0.1
    _last_progress: float = field(default=0.0, repr=False)
    _last: tuple[float, float | None, str] = field(default=(0, None, ""), repr=False)

    def input(self, slot: str) -> Path:
        """The single directory feeding `slot` (for slots that take one stage)."""
        paths = self.inputs.get(slot) or []
        if len(paths) != 1:
            raise KeyError(f"input slot {slot!r} has {len(paths)} directories, expected 1")
        return paths[0]

    def progress(self, done: float, total: float | None = None, unit: str = "", force: bool = False, **metrics: float) -> None:
        """Report progress (rate-limited, the final one always sent) and honour cancellation."""
        self.check_cancelled()
        now = time.monotonic()
        final = is_final(done, total)
        self._last = (done, total, unit)
        if force or final or now - self._last_progress >= self.min_progress_interval_s:
            self._last_progress = now
            self.publish_progress(done, total, unit, {k: float(v) for k, v in metrics.items()})

    def finish_progress(self) -> None:
        """The job is done: its bar ends full, whatever the stage reported last."""
        done, total, unit = self._last
        end = total if total is not None else max(done, 1)
        self.publish_progress(end, end, unit or "job", {})

    def log(self, message: str, level: str = "info") -> None:
        log.log(_LEVELS.get(level, logging.INFO), "[%s/%s] %s", self.stage, self.shard.index if self.shard else "-", message)
        self.publish_log(level, message)

    def check_cancelled(self) -> None:
        if self.cancelled.is_set():
            raise JobCancelled(f"run {self.run_id} was cancelled")


@dataclass
class MergeContext(StageContext):
    shard_dirs: list[Path] = field(default_factory=list)
    shard_metrics: list[dict[str, Any]] = field(default_factory=list)
