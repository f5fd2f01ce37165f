"""`extends`: one experiment built from several files.

Files are merged base-first, mappings recursively and everything else replaced, so an
experiment file states only what differs from its base. Alongside the data we merge the map of
where each key was set, so an error points at the file that actually set the bad value.
"""

from __future__ import annotations

import os
import posixpath
from dataclasses import dataclass
from typing import Any

from orchestrator.config.errors import ConfigError, Problem
from orchestrator.config.sources import Reader, display_name, normalize, split_main
from orchestrator.config.yamlparse import join_key, parse_document

MAX_FILES = 256

#: where a key was set: (file name or command-line argument, 1-based line or None)
Where = tuple[str, "int | None"]


@dataclass
class Tree:
    """A composed config before validation: data, where each dotted key came from, texts read."""

    data: dict[str, Any]
    marks: dict[str, Where]
    sources: dict[str, str]


def deep_merge(base: dict, base_marks: dict[str, Where], over: dict,
               over_marks: dict[str, Where]) -> tuple[dict, dict[str, Where]]:
    replaced: set[str] = set()

    def merge(b: dict, o: dict, prefix: str) -> dict:
        out = dict(b)
        for k, v in o.items():
            key = join_key(prefix, k)
            if isinstance(v, dict) and isinstance(b.get(k), dict):
                out[k] = merge(b[k], v, key)
            else:
                out[k] = v
                replaced.add(key)
        return out

    data = merge(base, over, "")
    marks = {k: w for k, w in base_marks.items() if not _under(k, replaced)}
    marks.update(over_marks)
    return data, marks


def _under(key: str, prefixes: set[str]) -> bool:
    if not prefixes:
        return False
    parts = key.split(".")
    return any(".".join(parts[:i]) in prefixes for i in range(1, len(parts) + 1))


def drop_marks(marks: dict[str, Where], key: str) -> None:
    """Forget where `key` and everything below it came from (its value was replaced)."""
    for k in [k for k in marks if k == key or k.startswith(key + ".")]:
        del marks[k]


class _Loader:
    def __init__(self, path: str | os.PathLike[str], reader: Reader):
        self.base, self.main = split_main(path)
        self.reader = reader
        self.sources: dict[str, str] = {}
        self.loaded = 0

    def show(self, name: str) -> str:
        return display_name(self.base, name)

    def read(self, name: str, ref: Where | None) -> str:
        shown = self.show(name)

        def fail(message: str) -> ConfigError:
            if ref is not None:
                return ConfigError.one(ref[0], ref[1], "extends", f"{message}: {shown}")
            return ConfigError.one(shown, None, "", message)

        try:
            text = self.reader.read(self.base, name)
        except FileNotFoundError:
            raise fail("file not found" if ref is None else "extended file not found") from None
        except IsADirectoryError:
            raise fail("is a directory, not a file" if ref is None else "extended path is a directory") from None
        except UnicodeDecodeError as e:
            raise ConfigError.one(shown, None, "", f"not UTF-8 text (invalid byte at offset {e.start})") from None
        except OSError as e:
            raise fail(f"cannot read file ({e.strerror or type(e).__name__})") from None
        self.sources[name] = text
        return text

    def load(self, name: str, chain: tuple[str, ...], ref: Where | None) -> tuple[dict, dict[str, Where]]:
        self.loaded += 1
        if self.loaded > MAX_FILES:
            assert ref is not None
            raise ConfigError.one(ref[0], ref[1], "extends", f"more than {MAX_FILES} files extended")
        shown = self.show(name)
        data, lines = parse_document(self.read(name, ref), shown)
        marks: dict[str, Where] = {k: (shown, line) for k, line in lines.items()}
        parents = self.parents(data, marks, shown)
        for k in [k for k in marks if k == "extends" or k.startswith("extends.")]:
            del marks[k]
        merged: dict = {}
        merged_marks: dict[str, Where] = {}
        for parent, where in parents:
            target = normalize(posixpath.join(posixpath.dirname(name), parent))
            if target in chain or target == name:
                loop = [*chain[chain.index(target):], name, target] if target in chain else [name, target]
                raise ConfigError.one(where[0], where[1], "extends",
                                      "extends cycle: " + " -> ".join(self.show(n) for n in loop))
            pdata, pmarks = self.load(target, (*chain, name), where)
            merged, merged_marks = deep_merge(merged, merged_marks, pdata, pmarks)
        return deep_merge(merged, merged_marks, data, marks)

    @staticmethod
    def parents(data: dict, marks: dict[str, Where], shown: str) -> list[tuple[str, Where]]:
        raw = data.pop("extends", None)
        where = marks.get("extends", (shown, None))
        if raw is None:
            return []
        items = [raw] if isinstance(raw, str) else raw
        if not isinstance(items, list):
            raise ConfigError.one(where[0], where[1], "extends", "expected a file name or a list of file names")
        out = []
        problems = []
        for i, item in enumerate(items):
            at = marks.get(f"extends.{i}", where) if isinstance(raw, list) else where
            if not isinstance(item, str) or not item.strip():
                problems.append(Problem(at[0], at[1], "extends", f"expected a file name, got {item!r}"))
            elif posixpath.isabs(item.replace(os.sep, "/")):
                problems.append(Problem(at[0], at[1], "extends",
                                        f"extends paths are relative to the file, got absolute {item!r}"))
            else:
                out.append((item, at))
        if problems:
            raise ConfigError(problems)
        return out


def load_tree(path: str | os.PathLike[str], reader: Reader) -> Tree:
    loader = _Loader(path, reader)
    data, marks = loader.load(loader.main, (), None)
    return Tree(data, marks, loader.sources)
