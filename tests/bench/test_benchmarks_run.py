"""Every benchmark still runs: its ``--quick`` form exits cleanly and ends on its headline. The
numbers are not checked here (they are read side by side by hand, on a quiet machine); what is
checked is that a change elsewhere has not broken a benchmark without anyone noticing."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent
README = BENCH.parents[1] / "README.md"
SCRIPTS = sorted(p for p in BENCH.glob("*.py") if not p.name.startswith(("test_", "_")))
#: The last line of each benchmark: `name: number unit`.
HEADLINE = re.compile(r"^[a-z0-9_]+: [0-9]+(\.[0-9]+)? (/s|ms|s|x|MB/s)$")


@pytest.mark.slow
@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_the_benchmark_runs_and_ends_on_its_headline(script):
    done = subprocess.run([sys.executable, str(script), "--quick"], capture_output=True, text=True, timeout=600,
                          cwd=BENCH.parents[1])
    assert done.returncode == 0, done.stderr[-4000:]
    last = done.stdout.strip().splitlines()[-1]
    assert HEADLINE.match(last), f"{script.name} ended on {last!r}"
    name = last.split(":")[0]
    assert f"{name}: X" in README.read_text(), f"README's benchmark list does not name {name}"
