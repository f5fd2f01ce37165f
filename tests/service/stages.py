"""Stage kinds that exist only for the service tests: small, deterministic, and controllable
(slow shards to kill a worker in, a deliberate failure, a stage that waits for cancellation,
a step counter that checkpoints and resumes)."""

from __future__ import annotations

import json
import os
import time

from pydantic import Field

from workers.stages.base import Input, Shard, Stage, StageConfig
from workers.stages.registry import register


class CountConfig(StageConfig):
    items: int = Field(8, ge=1)
    per_shard: int = Field(4, ge=1)
    seconds_per_item: float = Field(0.0, ge=0)
    offset: int = 0


@register
class Count(Stage):
    """Squares of `offset + i` for i < items, in shards of `per_shard`."""

    kind = "svctest_count"
    Config = CountConfig

    def shards(self, upstream):
        c = self.config
        starts = range(0, c.items, c.per_shard)
        return [Shard(i, len(starts), {"start": s, "stop": min(s + c.per_shard, c.items)}) for i, s in enumerate(starts)]

    def run(self, ctx):
        values = []
        start, stop = ctx.shard.params["start"], ctx.shard.params["stop"]
        for n, i in enumerate(range(start, stop)):
            deadline = time.monotonic() + self.config.seconds_per_item
            while time.monotonic() < deadline:
                ctx.progress(n, stop - start, "items")
                time.sleep(0.02)
            values.append((self.config.offset + i) ** 2)
            ctx.progress(n + 1, stop - start, "items")
        (ctx.output_dir / "values.json").write_text(json.dumps(values))
        return {"n": len(values)}

    def merge(self, ctx):
        values = [v for d in ctx.shard_dirs for v in json.loads((d / "values.json").read_text())]
        (ctx.output_dir / "values.json").write_text(json.dumps(values))
        return {"n": len(values), "sum": sum(values)}


class TotalConfig(StageConfig):
    scale: int = 1


@register
class Total(Stage):
    kind = "svctest_total"
    Config = TotalConfig
    inputs = {"values": Input(default="count")}

    def run(self, ctx):
        values = json.loads((ctx.input("values") / "values.json").read_text())
        total = self.config.scale * sum(values)
        (ctx.output_dir / "total.json").write_text(json.dumps(total))
        ctx.log(f"total is {total}")
        import torch

        return {"total": total, "upstream_n": ctx.input_metrics["values"][0]["n"], "torch_threads": torch.get_num_threads()}


class BoomConfig(StageConfig):
    message: str = "deliberate failure"


@register
class Boom(Stage):
    kind = "svctest_boom"
    Config = BoomConfig
    inputs = {"after": Input(default=None, optional=True)}

    def run(self, ctx):
        raise ValueError(self.config.message)


class WaitConfig(StageConfig):
    max_seconds: float = 60.0


@register
class Wait(Stage):
    """Runs until cancelled (or `max_seconds`), reporting progress."""

    kind = "svctest_wait"
    Config = WaitConfig

    def run(self, ctx):
        start = time.monotonic()
        while time.monotonic() - start < self.config.max_seconds:
            ctx.progress(time.monotonic() - start, self.config.max_seconds, "s")
            time.sleep(0.05)
        return {"waited": self.config.max_seconds}


class CheckpointedConfig(StageConfig):
    steps: int = Field(20, ge=1)
    seconds_per_step: float = Field(0.05, ge=0)


@register
class Checkpointed(Stage):
    """Counts `steps` steps, saving a checkpoint after every one and resuming from the last on
    start. The checkpoint carries a running sum and the pids of the processes that ran steps,
    so the result shows whether (and where) the count was picked up rather than restarted."""

    kind = "svctest_checkpointed"
    Config = CheckpointedConfig

    def run(self, ctx):
        steps = self.config.steps
        saved = ctx.load_checkpoint()
        state = json.loads(saved) if saved is not None else {"step": 0, "sum": 0, "pids": []}
        resumed_from = state["step"]
        if resumed_from:
            ctx.log(f"resumed from a checkpoint at step {resumed_from}")
        for i in range(resumed_from, steps):
            ctx.progress(i, steps, "steps")
            time.sleep(self.config.seconds_per_step)
            pids = state["pids"] if state["pids"][-1:] == [os.getpid()] else [*state["pids"], os.getpid()]
            state = {"step": i + 1, "sum": state["sum"] + i, "pids": pids}
            ctx.save_checkpoint(json.dumps(state).encode())
        ctx.progress(steps, steps, "steps")
        (ctx.output_dir / "count.json").write_text(json.dumps(state))
        return {"resumed_from": resumed_from, "steps_run_here": steps - resumed_from, "final_step": state["step"],
                "sum": state["sum"], "pids": state["pids"]}


def register_all() -> None:
    """Spawned test workers call this (importing the module registers the kinds)."""
