"""The contract between the orchestrator and a stage.

A stage is a class with a typed config, declared inputs, and three entry points: how it splits
into shards (decided on the orchestrator, from config and upstream metrics only), how one job runs
(inside a worker, on local directories), and how shard outputs merge. Stages never see the bus,
SQLite or the artifact store: the worker runtime hands them a context.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from workers.context import MergeContext, StageContext


class StageConfig(BaseModel):
    """Base of every stage's config: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Fields that change how a stage runs but not what it produces (e.g. a device or a
    #: batch size for inference only); they are left out of the fingerprint.
    execution_only: ClassVar[frozenset[str]] = frozenset()


@dataclass(frozen=True)
class Input:
    """One input slot of a stage: which upstream stage feeds it unless the YAML says otherwise."""

    default: str | None = None
    many: bool = False
    optional: bool = False
    doc: str = ""


@dataclass(frozen=True)
class Shard:
    """One piece of a sharded stage; `params` is stage-defined (episode range, demo ids, seeds)."""

    index: int
    count: int
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Upstream:
    """What the orchestrator knows of a finished upstream stage when it plans shards."""

    name: str
    kind: str
    fingerprint: str
    metrics: dict[str, Any]


class Stage(ABC):
    """A stage kind. Subclasses set `kind`, `Config` and `inputs`, and implement `run`."""

    kind: ClassVar[str]
    Config: ClassVar[type[StageConfig]]
    inputs: ClassVar[dict[str, Input]] = {}
    #: Bump to invalidate cached outputs when behaviour changes in a way the source hash misses.
    version: ClassVar[str] = "1"
    doc: ClassVar[str] = ""

    def __init__(self, config: StageConfig, seed: int = 0):
        self.config = config
        self.seed = seed

    def shards(self, upstream: dict[str, list[Upstream]]) -> list[Shard] | None:
        """Split into shards, or None to run as one job. Runs on the orchestrator: keep it cheap."""
        return None

    @abstractmethod
    def run(self, ctx: StageContext) -> dict[str, Any]:
        """Run the whole stage, or one shard of it (`ctx.shard`); write into `ctx.output_dir`
        and return JSON-serializable metrics."""

    def merge(self, ctx: MergeContext) -> dict[str, Any]:
        """Combine shard outputs (`ctx.shard_dirs`) into `ctx.output_dir`; return metrics."""
        raise NotImplementedError(f"stage kind {self.kind!r} declares shards but no merge")
