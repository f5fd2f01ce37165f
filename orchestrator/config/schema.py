"""The experiment model, generated from the closed stage registry.

Each stage kind contributes one block model: its own `Config` fields inline plus `kind`,
`inputs` and `retries`. The experiment's `stages` mapping is a union of those blocks tagged by
`kind`, so validation dispatches on the kind without ever importing anything a file names. Tests
and plugins register kinds at run time, so the generated model is cached per set of kinds.
"""

from __future__ import annotations

import difflib
from functools import lru_cache
from typing import Annotated, Any, ClassVar, Literal, Union

from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Discriminator, Field,
                      StringConstraints, TypeAdapter, ValidationError, WithJsonSchema, create_model,
                      model_validator)

from workers.stages import registry
from workers.stages.base import Stage, StageConfig
from workers.stages.envconfig import EnvConfig, merge

STAGE_NAME_PATTERN = r"^[a-z][a-z0-9_]*$"
EXPERIMENT_NAME_PATTERN = r"^[A-Za-z0-9_.-]+$"
#: Keys of a stage block that are not its kind's config.
BLOCK_KEYS = ("kind", "inputs", "retries")

StageName = Annotated[str, StringConstraints(pattern=STAGE_NAME_PATTERN)]


def _one_or_many(value: Any) -> Any:
    return [value] if isinstance(value, str) else value


#: A slot's upstream: one stage name or a list of them; held as a list once validated.
InputRefs = Annotated[
    list[str],
    BeforeValidator(_one_or_many),
    WithJsonSchema({"anyOf": [{"type": "string", "pattern": STAGE_NAME_PATTERN},
                              {"type": "array", "items": {"type": "string", "pattern": STAGE_NAME_PATTERN}}]}),
]


def close_names(word: str, names: Any) -> str:
    """` (did you mean 'x'?)` for messages, or nothing."""
    matches = difflib.get_close_matches(str(word), [str(n) for n in names], n=3, cutoff=0.6)
    return " (did you mean " + " or ".join(repr(m) for m in matches) + "?)" if matches else ""


class StageBlock(BaseModel):
    """What every stage block holds besides its kind's config fields."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: str = Field(description="stage kind from the registry; defaults to the stage's name")
    inputs: dict[str, InputRefs] = Field(
        default_factory=dict,
        description="input slot -> upstream stage name(s); unset slots use the kind's defaults")
    retries: int = Field(2, ge=0, description="how often a job is leased again after its worker died")


class GraphProblems(ValueError):
    """Input-wiring problems, each with its own location, raised from inside validation."""

    def __init__(self, problems: list[tuple[tuple[str, ...], str]]):
        self.problems = problems
        super().__init__("; ".join(f"{'.'.join(loc)}: {msg}" for loc, msg in problems))


class Experiment(BaseModel):
    """A validated experiment. Validated instances hold fully resolved inputs in each block."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Filled in on the generated subclass: kind -> stage class and kind -> block model.
    kinds: ClassVar[dict[str, type[Stage]]] = {}
    blocks: ClassVar[dict[str, type[StageBlock]]] = {}

    name: Annotated[str, StringConstraints(pattern=EXPERIMENT_NAME_PATTERN)] = Field(
        description="experiment name: letters, digits, '_', '.', '-'")
    description: str = ""
    seed: int = 0
    env: EnvConfig | None = Field(None, description="the simulated task every stage with an `env` field starts from")
    stages: dict[StageName, StageBlock] = Field(min_length=1)

    @classmethod
    def model_validate(cls, obj: Any, **kwargs: Any) -> Experiment:
        if cls is Experiment:  # the generic base cannot check stage configs; the generated one can
            return experiment_model().model_validate(obj, **kwargs)
        return super().model_validate(obj, **kwargs)

    @model_validator(mode="before")
    @classmethod
    def _default_kinds(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("stages"), dict):
            shared_env = data.get("env")
            stages = {}
            for name, block in data["stages"].items():
                if block is None:  # `random_data:` alone means "all defaults"
                    block = {}
                if isinstance(block, dict) and "kind" not in block:
                    block = {**block, "kind": name}
                stages[name] = _with_shared_env(block, shared_env, cls.kinds)
            data = {**data, "stages": stages}
        return data

    @model_validator(mode="after")
    def _wire_inputs(self) -> Experiment:
        kinds = type(self).kinds
        problems: list[tuple[tuple[str, ...], str]] = []
        resolved: dict[str, dict[str, list[str]]] = {}
        for name, block in self.stages.items():
            if block.kind not in kinds:
                continue
            resolved[name] = _resolve_slots(name, block, kinds[block.kind], self.stages, problems)
        if not problems:
            problems.extend(_cycles(resolved))
        if problems:
            raise GraphProblems(problems)
        for name, block in list(self.stages.items()):
            if name in resolved:
                # Store the resolved wiring so equal experiments compare equal and dump cleanly.
                self.stages[name] = block.model_copy(update={"inputs": resolved[name]})
        return self

    def block(self, name: str) -> StageBlock:
        try:
            return self.stages[name]
        except KeyError:
            raise KeyError(f"no stage {name!r}; stages: {', '.join(self.stages)}") from None

    def stage_class(self, name: str) -> type[Stage]:
        return type(self).kinds[self.block(name).kind]

    def inputs_of(self, name: str) -> dict[str, list[str]]:
        """Slot -> upstream stage names, defaults applied; every declared slot is present."""
        return {slot: list(refs) for slot, refs in self.block(name).inputs.items()}

    def stage_config(self, name: str) -> StageConfig:
        """The kind's own `Config` for a stage: its block without kind, inputs and retries."""
        config_cls = self.stage_class(name).Config
        block = self.block(name)
        return config_cls.model_validate({f: getattr(block, f) for f in config_cls.model_fields})

    def stage_order(self) -> list[str]:
        """Stages with every stage after its inputs; ties keep the file's order."""
        order: list[str] = []
        done: set[str] = set()
        pending = list(self.stages)
        while pending:
            for name in pending:
                if all(up in done for refs in self.inputs_of(name).values() for up in refs):
                    order.append(name)
                    done.add(name)
                    pending.remove(name)
                    break
            else:  # unreachable for validated experiments (cycles are rejected)
                raise ValueError(f"dependency cycle among {pending}")
        return order


_ENV = TypeAdapter(EnvConfig)


def _valid_env(env: Any) -> bool:
    try:
        _ENV.validate_python(env)
    except (ValidationError, TypeError, ValueError):
        return False
    return True


def _with_shared_env(block: Any, env: Any, kinds: dict[str, type[Stage]]) -> Any:
    """A stage whose config has an `env` field starts from the experiment's `env:`; the block's
    own `env` entries win. A block naming another task keeps its own env untouched."""
    if not isinstance(env, dict) or not isinstance(block, dict):
        return block
    stage = kinds.get(block.get("kind")) if isinstance(block.get("kind"), str) else None
    if stage is None or "env" not in stage.Config.model_fields:
        return block
    own = block.get("env")
    if not _valid_env(env):
        # The mistake is reported once, at `env`; the block keeps only what it says itself.
        if isinstance(own, dict) and "task" not in own and isinstance(env.get("task"), str):
            return {**block, "env": {**own, "task": env["task"]}}
        return block
    if own is None:
        return {**block, "env": env}
    if not isinstance(own, dict) or own.get("task", env.get("task")) != env.get("task"):
        return block
    return {**block, "env": merge(env, own)}


def _resolve_slots(name: str, block: StageBlock, stage: type[Stage], stages: dict[str, StageBlock],
                   problems: list[tuple[tuple[str, ...], str]]) -> dict[str, list[str]]:
    slots = stage.inputs
    for slot in block.inputs:
        if slot not in slots:
            known = f"its inputs are: {', '.join(slots)}" if slots else "it takes no inputs"
            problems.append((("stages", name, "inputs", slot),
                             f"stage kind {block.kind!r} has no input {slot!r}{close_names(slot, slots)}; {known}"))
    out: dict[str, list[str]] = {}
    for slot, spec in slots.items():
        loc = ("stages", name, "inputs", slot)
        if slot in block.inputs:
            refs = list(block.inputs[slot])
            for ref in refs:
                if ref not in stages:
                    problems.append((loc, f"no stage named {ref!r} in stages{close_names(ref, stages)}"))
            if len(set(refs)) != len(refs):
                problems.append((loc, "a stage is listed more than once"))
            if not refs and not spec.optional:
                problems.append((loc, f"stage {name!r} needs at least one stage in input {slot!r}"))
            elif not spec.many and len(refs) > 1:
                problems.append((loc, f"input {slot!r} takes exactly one stage, got {len(refs)}"))
            out[slot] = refs
        elif spec.default is not None and spec.default in stages:
            out[slot] = [spec.default]
        elif spec.optional:
            out[slot] = []
        elif spec.default is None:
            problems.append((loc, f"stage {name!r} needs input {slot!r}; set it with stages.{name}.inputs.{slot}"))
        else:
            problems.append((loc, f"stage {name!r} needs input {slot!r}, which defaults to stage "
                                  f"{spec.default!r}, but there is no such stage; add it or set "
                                  f"stages.{name}.inputs.{slot}"))
    return out


def _cycles(resolved: dict[str, dict[str, list[str]]]) -> list[tuple[tuple[str, ...], str]]:
    found: list[tuple[tuple[str, ...], str]] = []
    seen_cycles: set[frozenset[str]] = set()
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        path.append(node)
        for refs in resolved.get(node, {}).values():
            for up in refs:
                if state.get(up) == 1:
                    loop = path[path.index(up):] + [up]
                    if frozenset(loop) not in seen_cycles:
                        seen_cycles.add(frozenset(loop))
                        found.append((("stages", up, "inputs"), "dependency cycle: " + " -> ".join(loop)))
                elif up in resolved and up not in state:
                    visit(up)
        path.pop()
        state[node] = 2

    for node in resolved:
        if node not in state:
            visit(node)
    return found


def _class_name(kind: str) -> str:
    return "".join(part.capitalize() for part in kind.split("_")) + "Stage"


def _block_model(kind: str, stage: type[Stage]) -> type[StageBlock]:
    clash = set(BLOCK_KEYS) & set(stage.Config.model_fields)
    if clash:
        raise TypeError(f"stage kind {kind!r}: Config fields {sorted(clash)} clash with the block keys {BLOCK_KEYS}")
    return create_model(
        _class_name(kind),
        __base__=(StageBlock, stage.Config),
        __module__=__name__,
        __doc__=stage.doc or (stage.__doc__ or "").strip() or None,
        kind=(Literal[kind], Field(kind, description=f"stage kind (here {kind!r})")),
    )


def _no_kinds(value: Any) -> Any:
    raise ValueError("no stage kinds are registered")


@lru_cache(maxsize=32)
def _build(stages: tuple[tuple[str, type[Stage]], ...]) -> type[Experiment]:
    blocks = {kind: _block_model(kind, cls) for kind, cls in stages}
    members = tuple(blocks.values())
    if not members:
        value: Any = Annotated[Any, AfterValidator(_no_kinds)]
    elif len(members) == 1:
        value = members[0]
    else:
        value = Annotated[Union[members], Discriminator("kind")]  # noqa: UP007 (tuple of types)
    model = create_model("Experiment", __base__=Experiment, __module__=__name__,
                         stages=(dict[StageName, value], Field(min_length=1)))
    model.kinds = dict(stages)
    model.blocks = blocks
    return model


def experiment_model() -> type[Experiment]:
    """The experiment model for the kinds registered now."""
    return _build(tuple(sorted(registry.all_stages().items(), key=lambda kv: kv[0])))


def block_model(kind: str) -> type[StageBlock] | None:
    return experiment_model().blocks.get(kind)
