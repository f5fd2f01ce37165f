"""`mail-lfd run`'s engine: orchestrator and spawned local workers in one call."""

from __future__ import annotations

import json
import os
import textwrap

from rich.console import Console

from orchestrator.config import resolve
from orchestrator.embedded import run_embedded

from tests.service import stages


def test_embedded_run_succeeds_then_is_cached_and_fails_clearly(tmp_path, capsys):
    path = tmp_path / "exp.yaml"
    path.write_text(textwrap.dedent("""
        name: embedded
        stages:
          count: {kind: svctest_count, items: 6, per_shard: 2, seconds_per_item: 0.02}
          total: {kind: svctest_total, scale: 2}
        """))
    artifacts = str(tmp_path / "artifacts")
    console = Console(file=open(tmp_path / "progress.txt", "w"), width=200)
    code = run_embedded(resolve(str(path)), artifacts=artifacts, workers=2, console=console, prepare=stages.register_all)
    assert code == 0
    summary = capsys.readouterr().out
    assert "MAIL run summary" in summary and "svctest_total" in summary and "succeeded" in summary
    runs = sorted((tmp_path / "artifacts" / "runs").iterdir())
    report = json.loads((runs[0] / "report.json").read_text())
    assert report["status"] == "succeeded"
    assert report["stages"]["total"]["metrics"]["total"] == 2 * sum(i * i for i in range(6))
    # two workers on this host split its cores instead of each running torch on all of them
    assert report["stages"]["total"]["metrics"]["torch_threads"] == max(1, (os.cpu_count() or 1) // 2)
    assert (tmp_path / "artifacts" / "logs" / "worker-0.log").is_file()

    assert run_embedded(resolve(str(path)), artifacts=artifacts, workers=1, console=console,
                        prepare=stages.register_all) == 0
    runs = sorted((tmp_path / "artifacts" / "runs").iterdir(), key=lambda p: p.stat().st_mtime)
    second = json.loads((runs[-1] / "report.json").read_text())
    assert all(s["cached"] for s in second["stages"].values())

    failing = tmp_path / "fail.yaml"
    failing.write_text("name: bad\nstages:\n  boom: {kind: svctest_boom, message: wires crossed}\n")
    assert run_embedded(resolve(str(failing)), artifacts=artifacts, workers=1, console=console,
                        prepare=stages.register_all) == 1
    assert "wires crossed" in capsys.readouterr().out + (tmp_path / "progress.txt").read_text()
