"""`key=value` overrides and sweep values, typed by the schema.

A command line has no types, so the annotation the key lands on decides: text fields keep the
text as written (a `name=yes` stays "yes", not YAML's true), everything else is read as a YAML
value and left to pydantic. Keys are checked against the schema first, so a typo is reported
with the names that do exist.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from orchestrator.config.compose import Where, drop_marks
from orchestrator.config.errors import ConfigError, Problem
from orchestrator.config.paths import PathError, annotation_at, is_text, members
from orchestrator.config.schema import Experiment
from orchestrator.config.yamlparse import parse_value

_NULLS = {"null", "Null", "NULL", "~"}
_BRACKETS = {"[": "]", "{": "}", "(": ")"}


@dataclass(frozen=True)
class Assignment:
    """Set `key` to a value: `text` (typed when applied) or an already typed `value`."""

    key: str
    where: Where
    text: str | None = None
    value: Any = None

    @property
    def parts(self) -> list[str]:
        return self.key.split(".")


def parse_assignment(arg: str, source: str) -> tuple[str, str]:
    key, sep, value = arg.partition("=")
    key = key.strip()
    if not sep:
        raise ConfigError.one(source, None, key, "expected key=value")
    if not key or any(not part for part in key.split(".")):
        raise ConfigError.one(source, None, key, "expected a dotted key such as stages.dynamics.lr")
    return key, value


def override(arg: str) -> Assignment:
    source = f"command line: {arg}"
    key, text = parse_assignment(arg, source)
    return Assignment(key, (source, None), text=text)


def split_values(text: str) -> list[str]:
    """Split on commas that are outside brackets and quotes: `[1,2],[3,4]` is two values."""
    values, current, stack, quote = [], [], [], None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in _BRACKETS:
            stack.append(_BRACKETS[ch])
        elif stack and ch == stack[-1]:
            stack.pop()
        elif ch == "," and not stack:
            values.append("".join(current))
            current = []
            continue
        current.append(ch)
    values.append("".join(current))
    return values


def cli_sweep(arg: str) -> tuple[str, list[Assignment]]:
    key, text = parse_assignment(arg, f"command line: --sweep {arg}")
    return key, [Assignment(key, (f"command line: --sweep {key}={v}", None), text=v) for v in split_values(text)]


def coerce(tp: Any, text: str, where: Where, key: str) -> Any:
    options, nullable = members(tp)
    if options and all(is_text(o) for o in options):
        return None if nullable and text in _NULLS else text
    value = parse_value(text, where[0], key)
    if any(is_text(o) for o in options) and not isinstance(value, (list, dict)):
        # A union that takes text: keep the text unless YAML found a type the union names.
        if not (value is None and nullable) and type(value) not in options:
            return text
    return value


def order(assignments: list[Assignment]) -> list[Assignment]:
    """Stage kinds first: they decide how the other keys of their block are typed."""
    def is_kind(a: Assignment) -> bool:
        p = a.parts
        return len(p) == 3 and p[0] == "stages" and p[2] == "kind"
    return [a for a in assignments if is_kind(a)] + [a for a in assignments if not is_kind(a)]


def check_key(model: type[Experiment], a: Assignment, data: dict) -> Any:
    try:
        return annotation_at(model, a.parts, data)
    except PathError as e:
        raise ConfigError.one(a.where[0], a.where[1], e.key, e.message) from None


def apply(model: type[Experiment], data: dict, marks: dict[str, Where], a: Assignment) -> Any:
    """Set one key in `data` (in place) and record where it came from; returns the value set."""
    tp = check_key(model, a, data)
    value = coerce(tp, a.text, a.where, a.key) if a.text is not None else a.value
    parts = a.parts
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            raise ConfigError.one(a.where[0], a.where[1], ".".join(parts[: i + 1]),
                                  f"cannot set {a.key}: this key holds a single value, not a mapping")
        node = child
    node[parts[-1]] = value
    drop_marks(marks, a.key)
    marks[a.key] = a.where
    return value


def apply_all(model: type[Experiment], data: dict, marks: dict[str, Where],
              assignments: list[Assignment]) -> dict[str, Any]:
    problems: list[Problem] = []
    applied: dict[str, Any] = {}
    for a in order(assignments):
        try:
            applied[a.key] = apply(model, data, marks, a)
        except ConfigError as e:
            problems.extend(e.problems)
    if problems:
        raise ConfigError(problems)
    return applied
