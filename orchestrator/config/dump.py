"""The fully resolved config as YAML, for the run directory.

A run must be reproducible from its `config.yaml` alone: no `extends` to chase, no sweep to
expand, every default written out, inputs wired explicitly. `load` reads it back to an equal
experiment.
"""

from __future__ import annotations

import enum
import pathlib
from typing import Any

import yaml
from pydantic_core import to_jsonable_python

from orchestrator.config.schema import BLOCK_KEYS, Experiment


def _plain(value: Any) -> Any:
    """Python-mode dump values as YAML-safe data (floats keep inf and nan, which JSON mode loses)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (set, frozenset)):
        items = [_plain(v) for v in value]
        try:
            return sorted(items)
        except TypeError:
            return items
    if isinstance(value, enum.Enum):
        return _plain(value.value)
    if isinstance(value, pathlib.PurePath):
        return value.as_posix()
    return _plain(to_jsonable_python(value))


def resolved_dict(experiment: Experiment) -> dict[str, Any]:
    stages: dict[str, Any] = {}
    for name, block in experiment.stages.items():
        slots = experiment.stage_class(name).inputs
        inputs = {slot: refs[0] if len(refs) == 1 and not slots[slot].many else list(refs)
                  for slot, refs in block.inputs.items()}
        config = experiment.stage_config(name).model_dump(mode="python", by_alias=True)
        stages[name] = {"kind": block.kind, "inputs": inputs, "retries": block.retries,
                        **{k: _plain(v) for k, v in config.items() if k not in BLOCK_KEYS}}
    return {"name": experiment.name, "description": experiment.description, "seed": experiment.seed,
            "stages": stages}


def dump_resolved(experiment: Experiment) -> str:
    text = yaml.safe_dump(resolved_dict(experiment), sort_keys=False, allow_unicode=True,
                          default_flow_style=False, width=100)
    return "# fully resolved by mail-lfd: every default filled in, no extends, no sweep\n" + text
