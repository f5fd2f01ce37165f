"""The JSON Schema of experiment files, for editors (`mail-lfd schema`).

It describes files, not validated experiments: any file may be completed by what it `extends`,
so nothing is required, and a stage's `kind` may be left out when the stage is named after its
kind. It cannot check input wiring; `mail-lfd validate` does.
"""

from __future__ import annotations

from typing import Any

from pydantic.json_schema import models_json_schema

from orchestrator.config.schema import STAGE_NAME_PATTERN, experiment_model

DIALECT = "https://json-schema.org/draft/2020-12/schema"


def _drop_required(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _drop_required(v) for k, v in node.items()
                if not (k == "required" and isinstance(v, list))}
    if isinstance(node, list):
        return [_drop_required(v) for v in node]
    return node


def json_schema() -> dict[str, Any]:
    model = experiment_model()
    blocks = model.blocks
    refs, top = models_json_schema([(model, "validation"), *((b, "validation") for b in blocks.values())],
                                   ref_template="#/$defs/{model}")
    defs = _drop_required(top.get("$defs", {}))
    experiment_def = defs.pop(refs[(model, "validation")]["$ref"].rsplit("/", 1)[-1])
    block_refs = {kind: refs[(b, "validation")] for kind, b in blocks.items()}

    any_stage: Any = {"anyOf": [{"allOf": [ref, {"required": ["kind"]}]} for ref in block_refs.values()]} \
        if block_refs else False
    defs["AnyStage"] = any_stage
    nullable_any = {"anyOf": [{"$ref": "#/$defs/AnyStage"}, {"type": "null"}]}
    stages = {
        "type": "object",
        "description": "stage name -> stage block (the kind's config fields plus kind, inputs, retries)",
        "propertyNames": {"pattern": STAGE_NAME_PATTERN},
        "properties": {kind: {"anyOf": [ref, {"$ref": "#/$defs/AnyStage"}, {"type": "null"}]}
                       for kind, ref in block_refs.items()},
        "additionalProperties": nullable_any,
    }
    properties = dict(experiment_def.get("properties", {}))
    properties.pop("stages", None)
    return {
        "$schema": DIALECT,
        "title": "mail-lfd experiment",
        "description": "One experiment file. Keys set by the files it extends need not be repeated.",
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "extends": {
                "description": "file(s) this one builds on, relative to this file; later ones and this file win",
                "anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}}],
            },
            **properties,
            "stages": stages,
            "sweep": {
                "description": "dotted key -> values; one run per point of the cartesian product",
                "type": "object",
                "additionalProperties": {"type": "array", "minItems": 1},
            },
        },
        "$defs": defs,
    }
