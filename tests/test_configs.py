"""Every experiment file shipped in configs/ validates and plans."""

from pathlib import Path

import pytest

from orchestrator.config import resolve
from orchestrator.embedded import oversubscribed_stages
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


def test_a_sweep_whose_stage_pins_more_torch_threads_than_the_cores_share_is_named():
    config = Path(__file__).resolve().parents[1] / "configs" / "three_boxes_3to2.yaml"  # its dmfd pins 2 threads
    sweep = ["stages.convert.planner.cost.grasp_weight=0,0.01"]
    two_points = resolve(config, sweeps=sweep)
    assert oversubscribed_stages(two_points, workers=2, cores=2) == ["dmfd"]
    assert oversubscribed_stages(two_points, workers=2, cores=4) == []
    assert oversubscribed_stages(two_points, workers=1, cores=2) == []  # one point at a time
    assert oversubscribed_stages(two_points[:1], workers=2, cores=2) == []  # no sweep
    assert oversubscribed_stages(resolve(config, overrides=["stages.dmfd.torch_threads=1"], sweeps=sweep),
                                 workers=2, cores=2) == []
    three_single = resolve(config, overrides=["stages.dmfd.torch_threads=1"],
                           sweeps=["stages.convert.planner.cost.grasp_weight=0,0.01,0.1"])
    assert oversubscribed_stages(three_single, workers=3, cores=2) == []  # torch_threads=1 is already the advice
