"""The closed registry of stage kinds.

YAML names a stage kind by string; only kinds registered here from Python code exist, so no
experiment file can make the service import or instantiate anything else.
"""

from __future__ import annotations

import hashlib
import inspect
from functools import cache
from pathlib import Path

from workers.stages.base import Stage

_REGISTRY: dict[str, type[Stage]] = {}


def register(cls: type[Stage]) -> type[Stage]:
    """Class decorator adding a stage kind. Re-registering the same class is a no-op."""
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind.isidentifier():
        raise TypeError(f"{cls.__name__}.kind must be an identifier string, got {kind!r}")
    existing = _REGISTRY.get(kind)
    if existing is not None and existing.__qualname__ != cls.__qualname__:
        raise ValueError(f"stage kind {kind!r} is already registered by {existing.__qualname__}")
    _REGISTRY[kind] = cls
    _source_digest.cache_clear()
    return cls


def get(kind: str) -> type[Stage]:
    try:
        return _REGISTRY[kind]
    except KeyError:
        raise KeyError(f"unknown stage kind {kind!r}; known kinds: {', '.join(sorted(_REGISTRY)) or '(none)'}") from None


def kinds() -> list[str]:
    return sorted(_REGISTRY)


def all_stages() -> dict[str, type[Stage]]:
    return dict(_REGISTRY)


@cache
def _package_digest() -> str:
    """Hash of every Python source of the `workers` package: what a stage's output depends on."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@cache
def _source_digest(kind: str) -> str:
    cls = get(kind)
    h = hashlib.sha256(_package_digest().encode())
    source_file = inspect.getsourcefile(cls)
    if source_file:
        h.update(Path(source_file).read_bytes())
    h.update(cls.version.encode())
    return h.hexdigest()[:16]


def code_version(kind: str) -> str:
    """The code-version part of a stage's fingerprint; workers compare theirs before leasing."""
    return _source_digest(kind)
