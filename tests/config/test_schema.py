"""The registry-built model: kinds, input wiring, the accessors, and the JSON Schema for editors."""

from __future__ import annotations

import json
import re

import pytest
from pydantic import Field

from orchestrator.config import ConfigError, Experiment, experiment_model, json_schema, load
from workers.stages.base import Stage, StageConfig
from workers.stages.registry import register

from .conftest import CfgtestModel, CfgtestSource


def test_unknown_explicit_kind_names_the_stage_and_known_kinds(write):
    main = write("x.yaml", "name: x\nstages:\n  data:\n    kind: cfgtest_sorce\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    (p,) = e.value.problems
    assert p.key == "stages.data.kind" and p.line == 4
    assert "unknown stage kind 'cfgtest_sorce'" in p.message
    assert "did you mean 'cfgtest_source'" in p.message
    assert "cfgtest_model" in p.message and "cfgtest_source" in p.message


def test_stage_named_after_no_kind_says_to_set_kind(write):
    main = write("x.yaml", "name: x\nstages:\n  mystery: {episodes: 3}\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    (p,) = e.value.problems
    assert p.key == "stages.mystery" and p.line == 3
    assert "stages.mystery.kind" in p.message and "cfgtest_source" in p.message


def test_kind_defaults_to_stage_name_and_named_stages_can_pick_a_kind(write):
    main = write("x.yaml", """
        name: x
        stages:
          cfgtest_source: {}
          small:
            kind: cfgtest_source
            episodes: 2
          model:
            kind: cfgtest_model
            inputs: {data: small}
            retries: 0
    """)
    exp = load(main)
    assert exp.stages["cfgtest_source"].kind == "cfgtest_source"
    assert exp.stage_class("small") is CfgtestSource
    assert exp.inputs_of("model") == {"data": ["small"]}
    assert exp.stages["model"].retries == 0
    cfg = exp.stage_config("model")
    assert type(cfg) is CfgtestModel.Config and cfg.epochs == 3
    assert not hasattr(cfg, "inputs")


def test_bad_stage_name_and_negative_retries(write):
    main = write("x.yaml", "name: x\nstages:\n  Bad-Name: {kind: cfgtest_source}\n  "
                           "cfgtest_source: {retries: -1}\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    by_key = {p.key: p for p in e.value.problems}
    assert "invalid stage name" in by_key["stages.Bad-Name"].message
    assert by_key["stages.cfgtest_source.retries"].message == "expected an integer >= 0, got -1"


def test_default_inputs_are_applied(write):
    main = write("x.yaml", """
        name: x
        stages:
          cfgtest_source: {}
          cfgtest_model: {}
          cfgtest_merge: {}
    """)
    exp = load(main)
    assert exp.inputs_of("cfgtest_model") == {"data": ["cfgtest_source"]}
    # many slot gets its default as a list; the optional slot's default stage is absent
    assert exp.inputs_of("cfgtest_merge") == {"parts": ["cfgtest_model"], "extra": []}
    assert exp.stage_order() == ["cfgtest_source", "cfgtest_model", "cfgtest_merge"]


def test_optional_slot_uses_its_default_when_present_and_many_takes_lists(write):
    main = write("x.yaml", """
        name: x
        stages:
          cfgtest_source: {}
          cfgtest_extra: {kind: cfgtest_source}
          a: {kind: cfgtest_model}
          b: {kind: cfgtest_model, inputs: {data: [cfgtest_extra]}}
          cfgtest_merge:
            inputs: {parts: [a, b]}
    """)
    exp = load(main)
    assert exp.inputs_of("cfgtest_merge") == {"parts": ["a", "b"], "extra": ["cfgtest_extra"]}
    assert exp.inputs_of("b") == {"data": ["cfgtest_extra"]}
    order = exp.stage_order()
    assert order.index("cfgtest_extra") < order.index("b") < order.index("cfgtest_merge")


def test_input_slot_and_reference_errors(write):
    main = write("x.yaml", """
        name: x
        stages:
          cfgtest_source:
            inputs: {anything: cfgtest_model}
          cfgtest_model:
            inputs: {dta: cfgtest_source}
          m2:
            kind: cfgtest_model
            inputs: {data: [cfgtest_source, cfgtest_model]}
          m3:
            kind: cfgtest_model
            inputs: {data: cfgtest_sourc}
    """)
    with pytest.raises(ConfigError) as e:
        load(main)
    by_key = {p.key: p.message for p in e.value.problems}
    assert "no input 'anything'" in by_key["stages.cfgtest_source.inputs.anything"]
    assert "takes no inputs" in by_key["stages.cfgtest_source.inputs.anything"]
    assert "did you mean 'data'" in by_key["stages.cfgtest_model.inputs.dta"]
    assert "exactly one stage, got 2" in by_key["stages.m2.inputs.data"]
    assert "no stage named 'cfgtest_sourc'" in by_key["stages.m3.inputs.data"]
    lines = {p.key: p.line for p in e.value.problems}
    assert lines["stages.cfgtest_model.inputs.dta"] == 6


def test_required_input_whose_default_is_missing(write):
    main = write("x.yaml", "name: x\nstages:\n  cfgtest_model: {}\n  cfgtest_needs: {}\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    by_key = {p.key: p for p in e.value.problems}
    model = by_key["stages.cfgtest_model.inputs.data"]
    assert "'cfgtest_source'" in model.message and "stages.cfgtest_model.inputs.data" in model.message
    assert model.line == 3  # the block that lacks the input
    needs = by_key["stages.cfgtest_needs.inputs.src"]
    assert "needs input 'src'" in needs.message and "stages.cfgtest_needs.inputs.src" in needs.message


def test_dependency_cycles_are_named(write):
    main = write("x.yaml", """
        name: x
        stages:
          a: {kind: cfgtest_model, inputs: {data: b}}
          b: {kind: cfgtest_model, inputs: {data: c}}
          c: {kind: cfgtest_model, inputs: {data: a}}
          d: {kind: cfgtest_model, inputs: {data: d}}
    """)
    with pytest.raises(ConfigError) as e:
        load(main)
    messages = [p.message for p in e.value.problems]
    assert len(messages) == 2
    assert any(re.search(r"cycle: (a -> b -> c -> a|b -> c -> a -> b|c -> a -> b -> c)", m) for m in messages)
    assert "dependency cycle: d -> d" in messages


def test_union_member_labels_are_stripped_from_keys(write):
    main = write("x.yaml", "name: x\nstages:\n  cfgtest_source: {threshold: {a: 1}}\n")
    with pytest.raises(ConfigError) as e:
        load(main)
    (p,) = e.value.problems
    assert p.key == "stages.cfgtest_source.threshold"
    assert p.message == "expected a number or a list, got a mapping"


def test_model_is_rebuilt_when_a_kind_is_registered():
    before = experiment_model()
    assert experiment_model() is before  # cached while the kinds stay the same

    @register
    class CfgtestLate(Stage):
        kind = "cfgtest_late"

        class Config(StageConfig):
            width: int = Field(4, ge=1)

        def run(self, ctx):
            raise NotImplementedError

    after = experiment_model()
    assert after is not before and "cfgtest_late" in after.blocks
    exp = Experiment.model_validate({"name": "x", "stages": {"cfgtest_late": {"width": 8}}})
    assert isinstance(exp, after) and exp.stage_config("cfgtest_late").width == 8


def test_config_fields_may_not_shadow_block_keys():
    from orchestrator.config.schema import _block_model

    class Clash(Stage):
        kind = "cfgtest_clash"

        class Config(StageConfig):
            retries: int = 1

        def run(self, ctx):
            raise NotImplementedError

    with pytest.raises(TypeError, match="clash"):
        _block_model("cfgtest_clash", Clash)


def _refs(node, out):
    if isinstance(node, dict):
        if isinstance(node.get("$ref"), str):
            out.append(node["$ref"])
        for v in node.values():
            _refs(v, out)
    elif isinstance(node, list):
        for v in node:
            _refs(v, out)
    return out


def test_json_schema_is_a_valid_document_that_accepts_files():
    schema = json_schema()
    json.dumps(schema)  # plain JSON
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    props = schema["properties"]
    assert {"extends", "name", "description", "seed", "stages", "sweep"} <= set(props)
    assert schema["additionalProperties"] is False
    assert "cfgtest_source" in props["stages"]["properties"]
    for ref in _refs(schema, []):
        assert ref.startswith("#/$defs/") and ref.split("/")[-1] in schema["$defs"], ref
    source = json.dumps(schema["$defs"])
    assert '"episodes"' in source and '"epochs"' in source


def test_json_schema_meta_validates_and_checks_files():
    schema = json_schema()
    jsonschema = pytest.importorskip("jsonschema", reason="structure checked above; full check needs jsonschema")
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    good = {"extends": "base.yaml", "name": "x",
            "stages": {"cfgtest_source": {"episodes": 3}, "m": {"kind": "cfgtest_model", "epochs": 2}},
            "sweep": {"stages.m.lr": [0.1, 0.2]}}
    assert not list(validator.iter_errors(good))
    assert list(validator.iter_errors({"stages": {"cfgtest_source": {"episods": 3}}}))
    assert list(validator.iter_errors({"nmae": "x"}))
