"""Command-line overrides and sweeps, typed by the schema."""

from __future__ import annotations

import pytest

from orchestrator.config import ConfigError, load, resolve

BASE = """
name: x
stages:
  cfgtest_source: {}
  cfgtest_model: {}
"""


@pytest.fixture
def main(write):
    return write("x.yaml", BASE)


def test_overrides_are_typed_by_the_schema(main):
    exp = load(main, [
        "stages.cfgtest_source.episodes=42",
        "stages.cfgtest_source.scale=2",
        "stages.cfgtest_source.flag=yes",
        "stages.cfgtest_source.label=yes",
        "stages.cfgtest_source.sizes=[3, 4]",
        "stages.cfgtest_source.threshold=[0.1, 0.2]",
        "stages.cfgtest_model.optim.name=123",
        "stages.cfgtest_model.tags.a=5",
        "seed=7",
        "description=1.5",
    ])
    src = exp.stage_config("cfgtest_source")
    assert src.episodes == 42 and isinstance(src.episodes, int)
    assert src.scale == 2.0 and isinstance(src.scale, float)
    assert src.flag is True
    assert src.label == "yes"  # a str field keeps the text, YAML would have made it true
    assert src.sizes == [3, 4] and src.threshold == [0.1, 0.2]
    model = exp.stage_config("cfgtest_model")
    assert model.optim.name == "123" and model.tags == {"a": 5}
    assert exp.seed == 7 and exp.description == "1.5"


def test_optional_str_field_takes_null(main):
    assert load(main, ["stages.cfgtest_source.device=null"]).stage_config("cfgtest_source").device is None
    assert load(main, ["stages.cfgtest_source.device=cuda:0"]).stage_config("cfgtest_source").device == "cuda:0"


def test_override_type_error_names_the_command_line(main):
    with pytest.raises(ConfigError) as e:
        load(main, ["stages.cfgtest_model.epochs=abc"])
    assert str(e.value) == ("command line: stages.cfgtest_model.epochs=abc: stages.cfgtest_model.epochs: "
                            "expected an integer, got 'abc'")


def test_unknown_override_keys_list_close_names(main):
    with pytest.raises(ConfigError) as e:
        load(main, ["stages.cfgtest_model.epocs=3", "sed=1", "stages.cfgtest_model.optim.bta=1"])
    by_key = {p.key: p for p in e.value.problems}
    assert set(by_key) == {"stages.cfgtest_model.epocs", "sed", "stages.cfgtest_model.optim.bta"}
    assert "'epochs'" in by_key["stages.cfgtest_model.epocs"].message
    assert "'seed'" in by_key["sed"].message
    assert "betas" in by_key["stages.cfgtest_model.optim.bta"].message
    assert by_key["sed"].file == "command line: sed=1"


def test_override_cannot_reach_into_scalars_or_lists(main):
    with pytest.raises(ConfigError, match="single value"):
        load(main, ["seed.x=1"])
    with pytest.raises(ConfigError, match="is a list"):
        load(main, ["stages.cfgtest_source.sizes.0=1"])
    with pytest.raises(ConfigError, match="expected key=value"):
        load(main, ["seed"])


def test_overrides_can_add_a_stage_with_its_kind(main):
    exp = load(main, ["stages.extra.episodes=3", "stages.extra.kind=cfgtest_source",
                      "stages.cfgtest_model.inputs.data=extra"])
    assert exp.stage_config("extra").episodes == 3
    assert exp.inputs_of("cfgtest_model") == {"data": ["extra"]}


def test_override_replacing_a_bad_file_value_fixes_it(write):
    main = write("x.yaml", BASE.replace("cfgtest_model: {}", "cfgtest_model: {epochs: 0}"))
    with pytest.raises(ConfigError, match=r"x\.yaml:4: stages\.cfgtest_model\.epochs"):
        load(main)
    assert load(main, ["stages.cfgtest_model.epochs=2"]).stage_config("cfgtest_model").epochs == 2


def test_cli_sweeps_make_the_cartesian_product(main):
    runs = resolve(main, sweeps=["stages.cfgtest_model.lr=0.1,0.01", "stages.cfgtest_source.label=a,yes,c"])
    assert len(runs) == 6
    points = [r.point for r in runs]
    assert points[0] == {"stages.cfgtest_model.lr": 0.1, "stages.cfgtest_source.label": "a"}
    assert {p["stages.cfgtest_source.label"] for p in points} == {"a", "yes", "c"}
    assert len({tuple(p.items()) for p in points}) == 6
    for run in runs:
        assert run.experiment.stage_config("cfgtest_model").lr == run.point["stages.cfgtest_model.lr"]


def test_cli_sweep_values_split_outside_brackets(main):
    runs = resolve(main, sweeps=["stages.cfgtest_source.sizes=[1,2],[3],[]"])
    assert [r.experiment.stage_config("cfgtest_source").sizes for r in runs] == [[1, 2], [3], []]


def test_sweep_block_and_cli_sweeps_combine(write):
    main = write("x.yaml", BASE + "sweep:\n  stages.cfgtest_model.epochs: [1, 2, 3]\n  seed: [0, 1]\n")
    assert len(resolve(main)) == 6
    runs = resolve(main, sweeps=["stages.cfgtest_source.flag=true,false"])
    assert len(runs) == 12
    assert {r.experiment.seed for r in runs} == {0, 1}
    # an override of a swept key ends that sweep
    runs = resolve(main, overrides=["seed=5"])
    assert len(runs) == 3 and all(r.experiment.seed == 5 and "seed" not in r.point for r in runs)
    with pytest.raises(ConfigError, match="sweeps over several runs"):
        load(main)


def test_sweep_block_errors_point_at_the_value(write):
    main = write("x.yaml", BASE + "sweep:\n  stages.cfgtest_model.epochs:\n    - 1\n    - 0\n")
    with pytest.raises(ConfigError) as e:
        resolve(main)
    (p,) = e.value.problems
    assert (p.line, p.key) == (8, "stages.cfgtest_model.epochs")
    main = write("y.yaml", BASE + "sweep:\n  stages.cfgtest_model.epocs: [1]\n")
    with pytest.raises(ConfigError) as e:
        resolve(main)
    assert "'epochs'" in str(e.value)
    main = write("z.yaml", BASE + "sweep:\n  seed: []\n")
    with pytest.raises(ConfigError, match="non-empty list"):
        resolve(main)


def test_cli_sweep_and_override_of_the_same_key_conflict(main):
    with pytest.raises(ConfigError, match="both set"):
        resolve(main, overrides=["seed=1"], sweeps=["seed=1,2"])
