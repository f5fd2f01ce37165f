"""YAML text to plain data plus the line every key was written on.

PyYAML's constructors lose positions and silently let a later duplicate key win, so we compose
the node graph with the safe loader and build the data ourselves: that gives a line per dotted
key for error messages, rejects duplicate and non-string keys, refuses every tag beyond the plain
JSON-like ones (so no YAML can name Python objects), and bounds nesting and alias expansion so
hostile input ends in a ConfigError instead of a crash or a hang.
"""

from __future__ import annotations

from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from orchestrator.config.errors import ConfigError, Problem

MAX_DEPTH = 64
MAX_VALUES = 200_000
MAX_CHARS = 5_000_000

_T = "tag:yaml.org,2002:"
_SCALAR_TAGS = {_T + "str", _T + "int", _T + "float", _T + "bool", _T + "null"}
# Unquoted dates resolve to timestamps; no schema field wants a datetime, so keep the text.
_TEXT_TAGS = {_T + "timestamp"}

#: dotted key -> 1-based line
Marks = dict[str, int]


def join_key(prefix: str, part: str | int) -> str:
    return f"{prefix}.{part}" if prefix else str(part)


def _short_tag(tag: str) -> str:
    return "!!" + tag[len(_T):] if tag.startswith(_T) else tag


def _describe_scalar(node: ScalarNode) -> str:
    kind = {_T + "int": "an integer", _T + "float": "a number", _T + "bool": "a boolean",
            _T + "null": "null"}.get(node.tag, "a value")
    return f"{node.value!r} ({kind})" if kind != "null" else "null"


class _Builder:
    def __init__(self, loader: yaml.SafeLoader, source: str):
        self.loader = loader
        self.source = source
        self.marks: Marks = {}
        self.count = 0
        self.active: set[int] = set()

    def fail(self, node: Node, key: str, message: str) -> ConfigError:
        return ConfigError.one(self.source, node.start_mark.line + 1, key, message)

    def build(self, node: Node, key: str, depth: int) -> Any:
        self.count += 1
        if self.count > MAX_VALUES:
            raise self.fail(node, key, f"document too large (more than {MAX_VALUES} values once aliases are expanded)")
        if depth > MAX_DEPTH:
            raise self.fail(node, key, f"nested deeper than {MAX_DEPTH} levels")
        if id(node) in self.active:
            raise self.fail(node, key, "an alias refers to a value that contains it (recursive structure)")
        if isinstance(node, ScalarNode):
            return self.scalar(node, key)
        self.active.add(id(node))
        try:
            if isinstance(node, SequenceNode):
                if node.tag != _T + "seq":
                    raise self.fail(node, key, f"unsupported YAML tag {_short_tag(node.tag)}")
                out = []
                for i, item in enumerate(node.value):
                    item_key = join_key(key, i)
                    self.marks.setdefault(item_key, item.start_mark.line + 1)
                    out.append(self.build(item, item_key, depth + 1))
                return out
            if isinstance(node, MappingNode):
                if node.tag != _T + "map":
                    raise self.fail(node, key, f"unsupported YAML tag {_short_tag(node.tag)}")
                return self.mapping(node, key, depth)
            raise self.fail(node, key, "unsupported YAML node")
        finally:
            self.active.discard(id(node))

    def scalar(self, node: ScalarNode, key: str) -> Any:
        if node.tag in _TEXT_TAGS:
            return node.value
        if node.tag not in _SCALAR_TAGS:
            raise self.fail(node, key, f"unsupported YAML tag {_short_tag(node.tag)}")
        try:
            return self.loader.yaml_constructors[node.tag](self.loader, node)
        except Exception:  # e.g. `!!int abc`: PyYAML's constructors raise ValueError/KeyError
            raise self.fail(node, key, f"{node.value!r} is not a valid {_short_tag(node.tag)}") from None

    def mapping(self, node: MappingNode, key: str, depth: int) -> dict[str, Any]:
        merged: dict[str, Any] = {}
        own: dict[str, Any] = {}
        own_lines: dict[str, int] = {}
        for key_node, value_node in node.value:
            line = key_node.start_mark.line + 1
            if key_node.tag == _T + "merge":
                for source in self.merge_sources(value_node, key, depth):
                    for k, v in source.items():
                        merged.setdefault(k, v)
                continue
            if not isinstance(key_node, ScalarNode) or key_node.tag != _T + "str":
                shown = _describe_scalar(key_node) if isinstance(key_node, ScalarNode) else "a " + (
                    "list" if isinstance(key_node, SequenceNode) else "mapping")
                raise ConfigError.one(self.source, line, key,
                                      f"keys must be strings, got {shown}; quote the key")
            name = key_node.value
            child = join_key(key, name)
            if name in own:
                raise ConfigError.one(self.source, line, child,
                                      f"duplicate key {name!r} (first set on line {own_lines[name]})")
            own_lines[name] = line
            self.marks[child] = line
            own[name] = self.build(value_node, child, depth + 1)
        # YAML merge keys (`<<: *base`) fill in what the mapping does not set itself.
        for k, v in merged.items():
            own.setdefault(k, v)
        return own

    def merge_sources(self, node: Node, key: str, depth: int) -> list[dict[str, Any]]:
        nodes = node.value if isinstance(node, SequenceNode) else [node]
        out = []
        own_marks, self.marks = self.marks, {}
        try:
            for n in nodes:
                if not isinstance(n, MappingNode):
                    raise self.fail(n, key, "a merge key (<<) needs a mapping or a list of mappings")
                out.append(self.build(n, key, depth + 1))
        finally:
            # Merged-in values keep the line of the mapping that pulls them in.
            self.marks = own_marks
        return out


def _compose(text: str, source: str):
    if len(text) > MAX_CHARS:
        raise ConfigError.one(source, None, "", f"file too large (more than {MAX_CHARS} characters)")
    try:
        loader = yaml.SafeLoader(text)  # checks for unprintable characters right away
        return loader, loader.get_single_node()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        what = " ".join(p for p in (e.context, e.problem) if p) or "invalid YAML"
        raise ConfigError.one(source, mark.line + 1 if mark else None, "", f"YAML syntax error: {what}") from None
    except yaml.reader.ReaderError as e:
        line = text.count("\n", 0, max(e.position, 0)) + 1
        raise ConfigError.one(source, line, "", f"not valid YAML text: {e.reason} (character #x{e.character:04x})"
                              if isinstance(e.character, int) else f"not valid YAML text: {e.reason}") from None
    except yaml.YAMLError as e:
        raise ConfigError.one(source, None, "", f"YAML error: {e}") from None
    except RecursionError:
        raise ConfigError.one(source, None, "", f"nested deeper than {MAX_DEPTH} levels") from None


def parse_value(text: str, source: str, key: str = "") -> Any:
    """One YAML value (an override's right-hand side); an empty text is null, as in YAML."""
    loader, node = _compose(text, source)
    try:
        if node is None:
            return None
        try:
            return _Builder(loader, source).build(node, key, 0)
        except ConfigError as e:
            # Values on the command line have no lines worth showing.
            raise ConfigError(Problem(p.file, None, p.key or key, p.message) for p in e.problems) from None
    finally:
        loader.dispose()


def parse_document(text: str, source: str) -> tuple[dict[str, Any], Marks]:
    """A config file: its top-level mapping and the line of every dotted key in it."""
    loader, node = _compose(text, source)
    try:
        if node is None:
            raise ConfigError.one(source, None, "", "expected a mapping at the top level, got an empty document")
        if not isinstance(node, MappingNode) or node.tag != _T + "map":
            what = {ScalarNode: "a single value", SequenceNode: "a list"}.get(type(node), "something else")
            raise ConfigError.one(source, node.start_mark.line + 1, "",
                                  f"expected a mapping at the top level, got {what}")
        builder = _Builder(loader, source)
        try:
            data = builder.build(node, "", 0)
        except RecursionError:
            raise ConfigError.one(source, None, "", f"nested deeper than {MAX_DEPTH} levels") from None
        return data, builder.marks
    finally:
        loader.dispose()
