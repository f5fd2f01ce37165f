"""Pydantic's validation errors, rewritten for someone editing a YAML file.

Pydantic speaks of Python types and internal locations ("Input should be a valid integer",
`('stages', 'x', 'dynamics', 'epochs')`); users need the dotted key they wrote, the file and line
that set it, and what value was expected instead of the one found.
"""

from __future__ import annotations

import re
from typing import Any, Callable

from pydantic import BaseModel, ValidationError

from orchestrator.config.compose import Where
from orchestrator.config.errors import Problem
from orchestrator.config.paths import block_for, clean_loc, describe_type, field_names, members
from orchestrator.config.schema import Experiment, GraphProblems, close_names
from workers.stages import registry


def show(value: Any) -> str:
    """A value as YAML would spell it, short."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        text = repr(value)
        return text if len(text) <= 60 else text[:57] + "...'"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"a {type(value).__name__}"


def _noun(tp: Any) -> str:
    words = describe_type(tp) if tp is not None else "a value"
    return words if " or " not in words else "a value"


_COMPARE = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="),
            "less_than": ("lt", "<"), "less_than_equal": ("le", "<=")}
_EXPECT = {
    **dict.fromkeys(("int_type", "int_parsing", "int_from_float", "int_parsing_size"), "an integer"),
    **dict.fromkeys(("float_type", "float_parsing"), "a number"),
    "finite_number": "a finite number",
    **dict.fromkeys(("bool_type", "bool_parsing"), "true or false"),
    **dict.fromkeys(("string_type", "string_unicode", "str_type"), "a string"),
    **dict.fromkeys(("list_type", "tuple_type", "set_type", "frozen_set_type", "iterable_type"), "a list"),
    **dict.fromkeys(("dict_type", "model_type", "model_attributes_type", "dataclass_type",
                     "mapping_type"), "a mapping"),
    "none_required": "null",
}


def describe(err: dict[str, Any], tp: Any) -> str:
    kind, ctx = err["type"], err.get("ctx") or {}
    got = show(err.get("input"))
    if kind == "missing":
        return "missing required key"
    if kind in _EXPECT:
        return f"expected {_EXPECT[kind]}, got {got}"
    if kind in _COMPARE:
        name, op = _COMPARE[kind]
        return f"expected {_noun(tp)} {op} {ctx.get(name)}, got {got}"
    if kind == "multiple_of":
        return f"expected a multiple of {ctx.get('multiple_of')}, got {got}"
    if kind == "string_pattern_mismatch":
        return f"expected a string matching {ctx.get('pattern')}, got {got}"
    if kind == "string_too_short":
        return f"expected a string of at least {ctx.get('min_length')} characters, got {got}"
    if kind == "string_too_long":
        return f"expected a string of at most {ctx.get('max_length')} characters, got {got}"
    if kind == "too_short":
        return f"expected at least {ctx.get('min_length')} item(s), got {ctx.get('actual_length')}"
    if kind == "too_long":
        return f"expected at most {ctx.get('max_length')} item(s), got {ctx.get('actual_length')}"
    if kind in ("literal_error", "enum"):
        return f"expected {ctx.get('expected')}, got {got}"
    if kind in ("value_error", "assertion_error"):
        return str(ctx.get("error") or err["msg"])
    msg = err["msg"]
    return f"{msg[:1].lower()}{msg[1:]}, got {got}"


def _kind_problem(name: str, tag: Any, raw_block: Any) -> tuple[str, str]:
    known = registry.kinds()
    listing = ", ".join(known) or "(none registered)"
    if isinstance(raw_block, dict) and "kind" in raw_block:
        return f"stages.{name}.kind", f"unknown stage kind {show(tag)}{close_names(tag, known)}; known kinds: {listing}"
    return (f"stages.{name}",
            f"stage {name!r} sets no kind and {name!r} is not a stage kind{close_names(name, known)}; "
            f"set stages.{name}.kind to one of: {listing}")


def _tag_problem(parts: list[str], kind: str, ctx: dict[str, Any], tp: Any) -> tuple[str, str]:
    """A section whose tag key (such as env.task) is wrong or missing, reported at that key with
    the values it takes; pydantic's own message names the tag only in quotes and says the whole
    section is wrong."""
    tag_key = str(ctx.get("discriminator", "")).strip("'")
    key = ".".join([*parts, tag_key])
    tags = ctx.get("expected_tags") or ", ".join(repr(t) for t in _union_tags(tp, tag_key))
    if kind == "union_tag_not_found":
        return key, f"missing required key: one of {tags}"
    known = [t.strip().strip("'") for t in tags.split(",")]
    return key, f"expected one of {tags}, got {show(ctx.get('tag'))}{close_names(ctx.get('tag'), known)}"


def _union_tags(tp: Any, tag_key: str) -> list[str]:
    """The tag values of a discriminated union's members (pydantic's not-found error lists none)."""
    tags = []
    for option in members(tp)[0] if tp is not None else []:
        field = option.model_fields.get(tag_key) if isinstance(option, type) and issubclass(option, BaseModel) else None
        if field is not None and isinstance(field.default, str):
            tags.append(field.default)
    return tags


def _unknown_key(model: type[Experiment], parts: list[str], data: Any) -> str:
    parent_parts = parts[:-1]
    _, parent = clean_loc_parts(model, parent_parts, data)
    known: list[str] = []
    for option in members(parent)[0] if parent is not None else []:
        if isinstance(option, type) and issubclass(option, BaseModel):
            known += field_names(option)
    if not known:
        return "unknown key"
    listing = ", ".join(known) if len(known) <= 16 else ", ".join(known[:16]) + ", ..."
    return f"unknown key{close_names(parts[-1], known)}; known keys here: {listing}"


def clean_loc_parts(model: type[Experiment], parts: list[str], data: Any) -> tuple[list[str], Any]:
    # Parts already in user form carry no union tags: walk them as a plain location.
    if len(parts) >= 2 and parts[0] == "stages" and len(model.blocks) > 1:
        kind = data["stages"][parts[1]].get("kind", parts[1]) if _block(data, parts[1]) is not None else None
        loc: tuple[Any, ...] = ("stages", parts[1], kind, *parts[2:]) if block_for(model, kind) else tuple(parts)
    else:
        loc = tuple(parts)
    return clean_loc(model, loc, data)


def _block(data: Any, name: str) -> Any:
    stages = data.get("stages") if isinstance(data, dict) else None
    block = stages.get(name) if isinstance(stages, dict) else None
    return block if isinstance(block, dict) else None


_EXPECTED = re.compile(r"^expected (.*), got (.*)$")


def _merge_union_messages(problems: list[Problem]) -> list[Problem]:
    """One problem per key: a value that fits no member of a union gets one 'expected A or B'."""
    out: list[Problem] = []
    for p in problems:
        same = next((q for q in out if q.key == p.key and q.file == p.file and q.line == p.line), None)
        a = _EXPECTED.match(same.message) if same else None
        b = _EXPECTED.match(p.message)
        if same and a and b and a.group(2) == b.group(2):
            merged = Problem(p.file, p.line, p.key, f"expected {a.group(1)} or {b.group(1)}, got {b.group(2)}")
            out[out.index(same)] = merged
        else:
            out.append(p)
    return out


def problems_from(error: ValidationError, model: type[Experiment], data: Any,
                  where: Callable[[str], Where]) -> list[Problem]:
    problems: list[Problem] = []

    def add(key: str, message: str) -> None:
        file, line = where(key)
        problems.append(Problem(file, line, key, message))

    for err in error.errors():
        ctx = err.get("ctx") or {}
        if err["type"] == "value_error" and isinstance(ctx.get("error"), GraphProblems):
            for loc, message in ctx["error"].problems:
                add(".".join(loc), message)
            continue
        loc = err["loc"]
        stage_level = len(loc) == 2 and loc[0] == "stages"
        if stage_level and err["type"] == "union_tag_invalid":
            add(*_kind_problem(str(loc[1]), ctx.get("tag"), _block(data, str(loc[1]))))
            continue
        if (len(loc) == 3 and loc[0] == "stages" and loc[2] == "kind" and err["type"] == "literal_error"
                and len(model.blocks) == 1):
            add(*_kind_problem(str(loc[1]), err.get("input"), _block(data, str(loc[1]))))
            continue
        parts, tp = clean_loc(model, loc, data)
        key = ".".join(parts)
        if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
            add(*_tag_problem(parts, err["type"], ctx, tp))
            continue
        if loc and loc[-1] == "[key]" and len(loc) == 3 and loc[0] == "stages":
            add(key, f"invalid stage name {show(loc[1])}: use lowercase letters, digits and '_', "
                     "starting with a letter")
        elif err["type"] == "too_short" and tuple(loc) == ("stages",):
            add(key, "an experiment needs at least one stage")
        elif err["type"] == "extra_forbidden":
            add(key, _unknown_key(model, parts, data))
        else:
            add(key, describe(err, tp))
    return _merge_union_messages(problems)
