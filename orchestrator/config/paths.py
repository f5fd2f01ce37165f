"""Following dotted keys through the experiment model's type annotations.

Two users: overrides need the annotation a `key=value` lands on (to type the value, and to say
which names exist when a key is misspelt), and error reporting needs pydantic's error locations
turned back into the dotted keys the user wrote (dropping union member labels) plus the type
the value should have had.
"""

from __future__ import annotations

import enum
import pathlib
import types
import typing
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel

from orchestrator.config.schema import Experiment, close_names

_UNIONS = (Union, types.UnionType)
_SEQUENCES = (list, tuple, set, frozenset)


class PathError(Exception):
    """A dotted key that names nothing in the schema; `key` is the prefix that went wrong."""

    def __init__(self, key: str, message: str):
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")


def strip(tp: Any) -> Any:
    while get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    return tp


def members(tp: Any) -> tuple[list[Any], bool]:
    """Union members other than None (nested unions flattened, e.g. an optional discriminated
    union), and whether None is allowed."""
    tp = strip(tp)
    if get_origin(tp) not in _UNIONS:
        return [tp], False
    out: list[Any] = []
    nullable = False
    for arg in get_args(tp):
        inner, none = members(arg)
        nullable = nullable or none or strip(arg) is type(None)
        out.extend(a for a in inner if a is not type(None))
    return out, nullable


def is_text(tp: Any) -> bool:
    """Types whose values are plain text, so a command-line value is kept as written."""
    tp = strip(tp)
    if get_origin(tp) is Literal:
        return all(isinstance(a, str) for a in get_args(tp))
    if isinstance(tp, type):
        if issubclass(tp, enum.Enum):
            return all(isinstance(m.value, str) for m in tp)
        return issubclass(tp, (str, pathlib.PurePath))
    return False


def _fields(model: type[BaseModel]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        out[name] = info.annotation
        if isinstance(info.alias, str):
            out[info.alias] = info.annotation
    return out


def field_names(model: type[BaseModel]) -> list[str]:
    return [info.alias if isinstance(info.alias, str) else name for name, info in model.model_fields.items()]


def _stage_kind(data: Any, name: Any) -> Any:
    stages = data.get("stages") if isinstance(data, dict) else None
    block = stages.get(name) if isinstance(stages, dict) else None
    return block.get("kind", name) if isinstance(block, dict) else name


def block_for(model: type[Experiment], kind: Any) -> Any:
    return model.blocks.get(kind) if isinstance(kind, str) else None


def _is_any(tp: Any) -> bool:
    return tp is Any or tp is object or tp is None or isinstance(tp, typing.TypeVar)


def annotation_at(model: type[Experiment], parts: list[str], data: dict) -> Any:
    """The annotation at a dotted key an override sets; PathError if the schema has no such key."""
    tp: Any = model
    for i, part in enumerate(parts):
        here = ".".join(parts[: i + 1])
        if i == 1 and parts[0] == "stages":
            tp = block_for(model, _stage_kind(data, part)) or Any
            continue
        tp = _step(tp, part, here, ".".join(parts[:i]))
    return tp


def _step(tp: Any, part: str, here: str, parent: str) -> Any:
    options, _ = members(tp)
    if any(_is_any(o) for o in options):
        return Any
    keyed = [o for o in options if (isinstance(o, type) and issubclass(o, BaseModel)) or get_origin(o) is dict or o is dict]
    models = [o for o in keyed if isinstance(o, type) and issubclass(o, BaseModel)]
    for m in models:
        if part in _fields(m):
            return _fields(m)[part]
    dicts = [o for o in keyed if o not in models]
    if dicts:
        args = get_args(dicts[0])
        return args[1] if len(args) == 2 else Any
    if models:
        known = sorted({n for m in models for n in field_names(m)})
        raise PathError(here, f"unknown key{close_names(part, known)}; known keys here: {', '.join(known)}")
    if any(get_origin(o) in _SEQUENCES or o in _SEQUENCES for o in options):
        raise PathError(parent, "is a list; set the whole list, e.g. key=[1, 2]")
    raise PathError(parent, f"is a single value ({describe_type(tp)}) and has no key {part!r}")


def describe_type(tp: Any) -> str:
    options, nullable = members(tp)
    words = []
    for o in options:
        origin = get_origin(o) or o
        if o is bool:
            words.append("a boolean")
        elif o is int:
            words.append("an integer")
        elif o is float:
            words.append("a number")
        elif is_text(o) and get_origin(o) is not Literal:
            words.append("a string")
        elif origin in _SEQUENCES:
            words.append("a list")
        elif origin is dict or (isinstance(o, type) and issubclass(o, BaseModel)):
            words.append("a mapping")
        else:
            words.append("a value")
    if nullable:
        words.append("null")
    return " or ".join(dict.fromkeys(words)) or "a value"


def _labels(tp: Any) -> set[str]:
    names = {repr(tp), str(tp)}
    if isinstance(tp, type):
        names.add(tp.__name__)
    origin = get_origin(tp)
    if origin is not None:
        names.add(getattr(origin, "__name__", str(origin)))
    return names


def clean_loc(model: type[Experiment], loc: tuple[Any, ...], data: Any) -> tuple[list[str], Any]:
    """Pydantic's error location as the user's dotted key parts, and the annotation there
    (None when the key is not in the schema)."""
    parts: list[str] = []
    tp: Any = model
    i = 0
    multi = len(model.blocks) > 1
    while i < len(loc):
        el = loc[i]
        if el == "[key]" and i == len(loc) - 1:  # pydantic's marker for an invalid mapping key
            break
        if tp is model and el == "stages":
            parts.append("stages")
            if i + 1 < len(loc):
                name = loc[i + 1]
                parts.append(str(name))
                kind = _stage_kind(data, name)
                i += 2
                if multi and i < len(loc) and not (loc[i] == "[key]" and i == len(loc) - 1):
                    kind = loc[i]  # the discriminated union's tag: not part of the user's key
                    i += 1
                tp = block_for(model, kind)
                continue
            tp = dict
            i += 1
            continue
        options, _ = members(tp)
        if len(options) > 1:  # smart unions label errors with the member they tried
            match = [o for o in options if str(el) in _labels(o) or str(el).startswith(
                getattr(get_origin(o), "__name__", "\0"))]
            tp = match[0] if len(match) == 1 else Any
            i += 1
            continue
        tp = options[0] if options else Any
        parts.append(str(el))
        origin = get_origin(tp) or tp
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            tp = _fields(tp).get(el)
        elif origin is dict:
            args = get_args(tp)
            tp = args[1] if len(args) == 2 else Any
        elif origin in _SEQUENCES:
            args = get_args(tp)
            if origin is tuple and args and args[-1] is not Ellipsis and isinstance(el, int):
                tp = args[el] if el < len(args) else Any
            else:
                tp = args[0] if args else Any
        else:
            tp = Any
        i += 1
    return parts, tp
