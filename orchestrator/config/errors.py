"""The one exception every configuration problem ends in.

Users fix configs from the message alone, so each problem carries where the offending value was
set (file and line, or the command-line argument) and its dotted key; several problems are
reported together so one run of `mail-lfd validate` shows them all.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a config. `file` is a file name or `command line: key=value`."""

    file: str | None
    line: int | None
    key: str
    message: str

    def __str__(self) -> str:
        where = self.file or ""
        if where and self.line is not None:
            where = f"{where}:{self.line}"
        return ": ".join(part for part in (where, self.key, self.message) if part)


class ConfigError(ValueError):
    """Raised for any bad experiment config; `problems` lists every problem found."""

    def __init__(self, problems: Iterable[Problem]):
        unique: list[Problem] = []
        for problem in problems:
            if problem not in unique:
                unique.append(problem)
        if not unique:
            unique = [Problem(None, None, "", "invalid config")]
        self.problems: list[Problem] = unique
        super().__init__(str(self))

    @classmethod
    def one(cls, file: str | None, line: int | None, key: str, message: str) -> ConfigError:
        return cls([Problem(file, line, key, message)])

    def __str__(self) -> str:
        return "\n".join(str(p) for p in self.problems)

    def __reduce__(self):
        # Exceptions pickle through their args; ours are built from problems (workers, bus).
        return (type(self), (self.problems,))
