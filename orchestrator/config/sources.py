"""Where config texts come from.

The orchestrator may receive an experiment over the network as a bundle (the main file and every
file it extends), so loading never opens files itself: it asks a reader for a file by its name
relative to the main file's directory. The disk and a bundle then give the same texts under the
same names, and so the same configs and the same error messages.
"""

from __future__ import annotations

import os
import posixpath
from pathlib import Path
from typing import Mapping, Protocol


class Reader(Protocol):
    def read(self, base: str, name: str) -> str:
        """Text of `name` (posix, relative to `base`, the main file's directory as the user
        wrote it); FileNotFoundError when there is none."""


class DiskReader:
    """Reads files from the local file system."""

    def read(self, base: str, name: str) -> str:
        path = Path(base or ".") / name
        if path.is_dir():
            raise IsADirectoryError(str(path))
        return path.read_bytes().decode("utf-8")


class BundleReader:
    """Serves the texts gathered by `collect_sources`, keyed relative to the main file's dir."""

    def __init__(self, files: Mapping[str, str | bytes]):
        self.files: dict[str, str] = {}
        for name, text in files.items():
            key = normalize(name)
            self.files[key] = text.decode("utf-8") if isinstance(text, (bytes, bytearray)) else text

    def read(self, base: str, name: str) -> str:
        try:
            return self.files[normalize(name)]
        except KeyError:
            raise FileNotFoundError(name) from None


def normalize(name: str) -> str:
    return posixpath.normpath(name.replace(os.sep, "/"))


def split_main(path: str | os.PathLike[str]) -> tuple[str, str]:
    """(directory as written, main file's name in that directory) of the path a user gave."""
    text = normalize(os.fspath(path))
    return posixpath.dirname(text), posixpath.basename(text)


def display_name(base: str, name: str) -> str:
    """The file name shown in messages: the user's directory joined with the relative name."""
    return posixpath.normpath(posixpath.join(base, name)) if base else name
