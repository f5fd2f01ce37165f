"""Job dispatch over zenoh: how long from a job being leased to the worker starting it, from
submission to start for an idle worker, and how many progress messages per second get through.

    python tests/bench/dispatch_latency.py [--quick]

Everything runs for real: an orchestrator, spawned worker processes and a client on a loopback
bus. Last line: `dispatch_latency_p50: X ms` (lease -> start).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sqlite3
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
from pydantic import Field

from orchestrator.bus.messages import Progress
from orchestrator.bus.session import free_tcp_endpoint, open_session
from orchestrator.client import Client
from orchestrator.service import Orchestrator, OrchestratorSettings
from workers.runtime import WorkerSettings, worker_main
from workers.stages.base import Shard, Stage, StageConfig
from workers.stages.registry import register


class TickConfig(StageConfig):
    jobs: int = Field(1, ge=1)
    progress_messages: int = Field(0, ge=0)
    salt: int = Field(0, description="distinct values give distinct fingerprints, so nothing is cached")


@register
class Tick(Stage):
    """Does nothing but start (and optionally flood progress), so dispatch is all we time."""

    kind = "bench_tick"
    Config = TickConfig

    def shards(self, upstream):
        return [Shard(i, self.config.jobs) for i in range(self.config.jobs)] if self.config.jobs > 1 else None

    def run(self, ctx):
        n = self.config.progress_messages
        for i in range(n):
            ctx.progress(i + 1, n, "msgs", force=True)
        return {}

    def merge(self, ctx):
        return {}


def register_bench_stages() -> None:
    """Spawned workers import this module, which registers `bench_tick`."""


def experiment(tmp: Path, name: str, **config) -> str:
    body = ", ".join(f"{k}: {v}" for k, v in config.items())
    path = tmp / f"{name}.yaml"
    path.write_text(textwrap.dedent(f"""
        name: {name}
        stages:
          tick: {{kind: bench_tick, {body}}}
        """))
    return str(path)


def percentile_ms(values, q):
    return float(np.percentile(np.asarray(values) * 1e3, q)) if values else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    shard_jobs, single_runs, flood = (40, 10, 2000) if args.quick else (400, 50, 20000)

    tmp = Path(tempfile.mkdtemp(prefix="mail-bench-"))
    endpoint = free_tcp_endpoint()
    settings = OrchestratorSettings(artifacts=str(tmp / "artifacts"), listen=[endpoint], recovery_grace_s=0.5)
    ctx = mp.get_context("spawn")
    with Orchestrator(settings) as orch:
        ws = WorkerSettings(connect=[endpoint], progress_interval_s=0.0)
        procs = [ctx.Process(target=worker_main, args=(ws.model_dump_json(), register_bench_stages, str(tmp / f"w{i}.log")))
                 for i in range(2)]
        for p in procs:
            p.start()
        session = open_session("client", connect=[endpoint])
        client = Client(session)
        starts: dict[str, float] = {}
        received = [0]
        lock = threading.Lock()

        def on_progress(sample):
            msg = Progress.decode(sample.payload.to_bytes())
            with lock:
                received[0] += 1
                starts.setdefault(f"{msg.run_id}/{msg.shard}", msg.ts)

        sub = session.declare_subscriber("mail/run/*/progress/**", on_progress)
        try:
            deadline = time.monotonic() + 30
            while len(orch._alive) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)

            # 1. many shards queued at once: lease -> start per job
            run = client.submit(experiment(tmp, "shards", jobs=shard_jobs)).run_ids[0]
            client.wait([run], timeout_s=600)
            con = sqlite3.connect(tmp / "artifacts" / "state" / "orchestrator.sqlite")
            leased = {f"{run}/{idx:05d}": t for idx, t in con.execute(
                "SELECT shard_index, leased_at FROM jobs WHERE role='run' AND shard_index IS NOT NULL")}
            lease_to_start = [starts[k] - t for k, t in leased.items() if k in starts]

            # 2. an idle worker: submission -> start
            submit_to_start = []
            for i in range(single_runs):
                t0 = time.time()
                r = client.submit(experiment(tmp, f"single{i}", jobs=1, salt=i)).run_ids[0]
                client.wait([r], timeout_s=60, poll_s=0.05)
                submit_to_start.append(starts[f"{r}/all"] - t0)

            # 3. progress flood
            with lock:
                received[0] = 0
            t0 = time.monotonic()
            r = client.submit(experiment(tmp, "flood", progress_messages=flood)).run_ids[0]
            client.wait([r], timeout_s=600, poll_s=0.05)
            time.sleep(0.2)
            elapsed = time.monotonic() - t0
            with lock:
                got = received[0]
        finally:
            sub.undeclare()
            session.close()
            for p in procs:
                p.terminate()
            for p in procs:
                p.join(10)

    print(f"{'measure':32s} {'n':>6s} {'p50 ms':>9s} {'p99 ms':>9s}")
    print(f"{'lease -> start (queued shards)':32s} {len(lease_to_start):6d} {percentile_ms(lease_to_start, 50):9.2f} "
          f"{percentile_ms(lease_to_start, 99):9.2f}")
    print(f"{'submit -> start (idle worker)':32s} {len(submit_to_start):6d} {percentile_ms(submit_to_start, 50):9.2f} "
          f"{percentile_ms(submit_to_start, 99):9.2f}")
    print(f"progress messages: {got} of {flood + 1} received in {elapsed:.2f} s -> {got / elapsed:.0f} msg/s")
    print(f"dispatch_latency_p50: {percentile_ms(lease_to_start, 50):.2f} ms")


if __name__ == "__main__":
    sys.exit(main())
