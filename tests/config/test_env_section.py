"""The experiment's shared `env:` section and how stages inherit it."""

import textwrap

import pytest

from orchestrator.config import ConfigError, resolve

import workers.stages.builtin  # noqa: F401


def load(tmp_path, body, *overrides):
    path = tmp_path / "exp.yaml"
    path.write_text(textwrap.dedent(body))
    (r,) = resolve(str(path), overrides=overrides)
    return r.experiment


BODY = """
    name: envs
    env:
      task: cloth_fold
      cloth: {resolution: 10}
      pickers: {speed: 0.5}
    stages:
      teacher_demos: {}
      random_data:
        env: {cloth: {mass: 0.2}}
    """


def test_stages_start_from_the_shared_env_and_keep_their_own_entries(tmp_path):
    exp = load(tmp_path, BODY)
    teacher = exp.stage_config("teacher_demos").env
    rand = exp.stage_config("random_data").env
    assert teacher.task == rand.task == "cloth_fold"
    assert teacher.cloth.resolution == rand.cloth.resolution == 10
    assert rand.cloth.mass == 0.2 and teacher.cloth.mass != 0.2
    assert teacher.pickers.speed == 0.5


def test_a_nested_override_keeps_the_tasks_own_defaults(tmp_path):
    exp = load(tmp_path, "name: b\nenv: {task: three_boxes}\nstages:\n  teacher_demos: {}\n", "env.pickers.speed=0.4")
    env = exp.stage_config("teacher_demos").env
    from workers.sim.config import ThreeBoxesConfig

    assert env.pickers.speed == 0.4
    assert env.pickers.grasp_radius == ThreeBoxesConfig().pickers.grasp_radius


def test_an_invalid_shared_env_is_reported_once_where_it_is_written(tmp_path):
    with pytest.raises(ConfigError) as e:
        load(tmp_path, BODY, "env.cloth.resolution=one")
    assert [p.key for p in e.value.problems] == ["env.cloth.resolution"]


def test_the_shared_env_is_part_of_every_fingerprint(tmp_path):
    from orchestrator.plan import make_plan

    a = make_plan(load(tmp_path, BODY))
    b = make_plan(load(tmp_path, BODY, "env.cloth.resolution=12"))
    assert all(a.nodes[n].fingerprint != b.nodes[n].fingerprint for n in a.nodes)


@pytest.mark.parametrize("task_line,message", [
    ("task: clothfold", "expected one of 'cloth_fold', 'dry_cloth', 'three_boxes', got 'clothfold' (did you mean 'cloth_fold'?)"),
    ("cloth: {resolution: 10}", "missing required key: one of 'cloth_fold', 'dry_cloth', 'three_boxes'"),
])
def test_a_wrong_or_missing_task_names_the_task_key_and_the_tasks(tmp_path, task_line, message):
    with pytest.raises(ConfigError) as e:
        load(tmp_path, f"name: b\nstages:\n  teacher_demos:\n    env:\n      {task_line}\n")
    (problem,) = e.value.problems
    assert problem.key == "stages.teacher_demos.env.task" and problem.message == message
    assert problem.line == (5 if "task:" in task_line else 4)  # the task's line, or its section's
