"""Whatever text or structure arrives, loading ends in a valid config or a ConfigError."""

from __future__ import annotations

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orchestrator.config import BundleReader, ConfigError, Experiment, dump_resolved, resolve

FUZZ = settings(max_examples=70, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10, 10**20), st.floats(allow_nan=True),
                    st.text(max_size=8), st.sampled_from(["cfgtest_source", "cfgtest_model", "yes", "base.yaml"]))
keys = st.one_of(st.text(max_size=6), st.sampled_from([
    "name", "stages", "kind", "inputs", "retries", "episodes", "epochs", "data", "extends", "sweep",
    "cfgtest_source", "cfgtest_model", "cfgtest_merge", "optim", "seed", "stages.cfgtest_model.lr"]))
trees = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(keys, inner, max_size=5)), max_leaves=25)


def mostly(good, junk=scalars):
    """Usually a fitting value, sometimes anything: valid configs and near misses both."""
    return st.integers(0, 9).flatmap(lambda i: junk if i == 5 else good)


stage_blocks = st.fixed_dictionaries({}, optional={
    "kind": mostly(st.sampled_from(["cfgtest_source", "cfgtest_model", "cfgtest_merge", "nope"])),
    "inputs": mostly(st.dictionaries(st.sampled_from(["data", "parts", "extra", "bogus"]),
                                     st.sampled_from(["cfgtest_source", "cfgtest_model", "x", "zz"]), max_size=2),
                     trees),
    "retries": mostly(st.integers(-1, 3)),
    "episodes": mostly(st.integers(0, 5)),
    "label": mostly(st.text(max_size=5)),
    "epochs": mostly(st.integers(0, 5)),
    "lr": mostly(st.floats(0, 1)),
})
configs = st.fixed_dictionaries(
    {"name": mostly(st.sampled_from(["fz", "a.b-c"])),
     "stages": mostly(st.dictionaries(st.sampled_from(["cfgtest_source", "cfgtest_model", "cfgtest_merge", "x"]),
                                      st.one_of(st.none(), stage_blocks), min_size=1, max_size=3), trees)},
    optional={"seed": mostly(st.integers()),
              "sweep": mostly(st.dictionaries(st.sampled_from(["seed", "stages.cfgtest_model.lr"]),
                                              st.lists(st.integers(1, 3), min_size=1, max_size=3), max_size=2),
                              st.dictionaries(st.sampled_from(["nme", "seed"]), trees)),
              "extends": mostly(st.just("base.yaml"),
                                st.sampled_from(["x.yaml", "none.yaml", "../up.yaml", 3, [None]])),
              "description": mostly(st.text(max_size=10))})
overrides = st.lists(st.sampled_from([
    "seed=1", "stages.cfgtest_source.episodes=4", "stages.cfgtest_source.label=yes", "name=ok",
    "stages.cfgtest_source.episodes=x", "name==", "a.b=[", "stages.cfgtest_model.optim.name=yes", "stages=3",
    "stages.new.kind=cfgtest_source", "stages.cfgtest_model.inputs.data=cfgtest_source"]), max_size=2)


def outcome(text: str, overrides=()):
    files = {"x.yaml": text, "base.yaml": "stages: {cfgtest_source: {episodes: 2}}\n"}
    try:
        runs = resolve("x.yaml", overrides=overrides, reader=BundleReader(files))
    except ConfigError as e:
        assert e.problems and all(isinstance(p.message, str) and p.message for p in e.problems)
        return "error"
    assert runs and all(isinstance(r.experiment, Experiment) for r in runs)
    dump_resolved(runs[0].experiment)
    return "ok"


@FUZZ
@given(st.text(max_size=200))
def test_arbitrary_text(text):
    assert outcome(text) in ("ok", "error")


@FUZZ
@given(trees)
def test_arbitrary_structures(tree):
    assert outcome(yaml.safe_dump(tree)) in ("ok", "error")


@FUZZ
@given(configs, overrides)
def test_config_shaped_structures(config, overrides):
    assert outcome(yaml.safe_dump(config), overrides) in ("ok", "error")


def test_fuzz_strategies_reach_valid_configs():
    # The shaped strategy must be able to produce configs that pass, or the fuzzing proves little.
    text = yaml.safe_dump({"name": "fz", "stages": {"cfgtest_source": None}})
    assert outcome(text) == "ok"
