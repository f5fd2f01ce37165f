"""Every experiment file shipped in configs/ validates and plans."""

from pathlib import Path

import pytest

from orchestrator.config import resolve
from orchestrator.plan import make_plan

import workers.stages.builtin  # noqa: F401

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").rglob("*.yaml"))


def test_there_are_experiment_files():
    assert CONFIGS


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_config_validates_and_plans(path):
    for resolved in resolve(str(path)):
        plan = make_plan(resolved.experiment)
        assert plan.nodes and all(len(n.fingerprint) == 16 for n in plan.nodes.values())
