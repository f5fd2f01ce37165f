"""Every experiment file shipped in configs/ validates and plans, and its worlds compile."""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import pytest  # noqa: E402

from orchestrator.config import resolve  # noqa: E402
from orchestrator.embedded import oversubscribed_stages  # noqa: E402
from orchestrator.plan import make_plan  # noqa: E402

import workers.stages.builtin  # noqa: E402,F401
from workers.sim.tasks import TASKS  # noqa: E402

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").rglob("*.yaml"))


def test_there_are_experiment_files():
    assert CONFIGS


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_config_validates_and_plans(path):
    for resolved in resolve(str(path)):
        plan = make_plan(resolved.experiment)
        assert plan.nodes and all(len(n.fingerprint) == 16 for n in plan.nodes.values())


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_every_world_an_experiment_file_simulates_compiles_in_mujoco(path):
    """Validation alone let the 80x80 files through while MuJoCo refused their cloth (4 mm
    particles overlap on a 5 mm grid); each distinct env of the file's stages is built here."""
    envs = {}
    for resolved in resolve(str(path)):
        for name in resolved.experiment.stages:
            env = getattr(resolved.experiment.stage_config(name), "env", None)
            if env is not None:
                envs[env.model_dump_json()] = env
    for env in envs.values():
        model = mujoco.MjModel.from_xml_string(TASKS[env.task](env, 1).build_xml())
        assert model.opt.timestep == pytest.approx(env.timestep)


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
