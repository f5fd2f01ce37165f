"""The simulated environment as a stage config field, and as the experiment's shared `env:`.

Every MAIL stage runs against one task; an experiment says which once, at the top level (`env:`),
and each stage whose config has an `env` field starts from it (a stage block may still override
parts). Nested mappings merge into the named task's own defaults, so `env: {task: three_boxes,
pickers: {speed: 0.5}}` keeps the boxes' grasp radius and lift height.
"""

from __future__ import annotations

from typing import Annotated, Any, Union

from pydantic import BeforeValidator, Field

from workers.sim.config import ClothFoldConfig, DryClothConfig, ThreeBoxesConfig

_MODELS = {"cloth_fold": ClothFoldConfig, "dry_cloth": DryClothConfig, "three_boxes": ThreeBoxesConfig}


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _onto_task_defaults(data: Any) -> Any:
    model = _MODELS.get(data.get("task")) if isinstance(data, dict) else None
    if model is None:
        return data  # the discriminated union reports the missing or unknown task
    defaults = model().model_dump()
    return merge({k: v for k, v in defaults.items() if k in data and isinstance(defaults[k], dict)}, data)


EnvConfig = Annotated[
    Union[ClothFoldConfig, DryClothConfig, ThreeBoxesConfig],
    Field(discriminator="task"),
    BeforeValidator(_onto_task_defaults),
]
