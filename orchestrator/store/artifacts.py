"""The artifact store: stage outputs and run directories, local or behind an fsspec URL.

An output is complete when its manifest (`_COMPLETE.json`) exists. Locally the output is written
in a staging directory and renamed into place with the manifest already inside, so it appears
whole or not at all. On an fsspec store (no atomic directory rename) the files are uploaded
first and the manifest last: a crash mid-upload leaves an output without a manifest, which
counts as absent and is overwritten by the next attempt.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any

MANIFEST = "_COMPLETE.json"
_SAFE_PART = re.compile(r"^[A-Za-z0-9_.\-]+$")


class ArtifactError(RuntimeError):
    pass


def safe_key(key: str) -> str:
    """Keys are relative posix paths of plain names: no absolute paths, no `..`, no odd characters."""
    parts = key.split("/")
    if not key or any(p in ("", "..", ".") or not _SAFE_PART.match(p) for p in parts):
        raise ArtifactError(f"unsafe artifact key {key!r}")
    return key


def stage_key(kind: str, fingerprint: str) -> str:
    return safe_key(f"stages/{kind}-{fingerprint}")


def shards_key(kind: str, fingerprint: str) -> str:
    return safe_key(f"stages/{kind}-{fingerprint}.shards")


def shard_key(kind: str, fingerprint: str, index: int) -> str:
    return safe_key(f"{shards_key(kind, fingerprint)}/{index:05d}")


def checkpoint_key(output_key: str) -> str:
    """Where a job writing `output_key` keeps its resumable checkpoint (outside the output, which
    is only published when the job succeeds)."""
    return safe_key(f"checkpoints/{output_key}")


def run_key(run_id: str) -> str:
    return safe_key(f"runs/{run_id}")


def directory_problem(path: Path) -> str | None:
    """Makes ``path`` a directory (parents too); None, or why it cannot be one, for a message
    that names what the directory was for."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return f"{path} is a file, not a directory"
    except OSError as e:
        return f"cannot create {path} ({e.strerror})"
    return None


def _is_url(root: str) -> bool:
    return "://" in root and not root.startswith("file://")


class ArtifactStore:
    """Facade over a local directory or an fsspec filesystem, chosen by the root string."""

    def __init__(self, root: str | os.PathLike[str], cache_dir: str | os.PathLike[str] | None = None):
        root = str(root)
        self.root = root
        self.is_local = not _is_url(root)
        if self.is_local:
            local = root[len("file://") :] if root.startswith("file://") else root
            self._local = Path(local).expanduser().resolve()
            problem = directory_problem(self._local)
            if problem:
                raise ArtifactError(f"artifact root {root}: {problem}")
            self._fs = None
        else:
            import fsspec

            self._fs, self._remote = fsspec.core.url_to_fs(root)
            self._remote = self._remote.rstrip("/")
            digest = hashlib.sha256(root.encode()).hexdigest()[:12]
            base = Path(cache_dir) if cache_dir else Path(tempfile.gettempdir()) / "mail-lfd-cache"
            self._local = (base / digest).resolve()
            self._local.mkdir(parents=True, exist_ok=True)

    # -- reading -------------------------------------------------------------------------------

    def _remote_path(self, key: str) -> str:
        return f"{self._remote}/{safe_key(key)}"

    def is_complete(self, key: str) -> bool:
        if self.is_local:
            return (self._local / safe_key(key) / MANIFEST).is_file()
        return self._fs.exists(f"{self._remote_path(key)}/{MANIFEST}")

    def manifest(self, key: str) -> dict[str, Any] | None:
        try:
            if self.is_local:
                text = (self._local / safe_key(key) / MANIFEST).read_text()
            else:
                with self._fs.open(f"{self._remote_path(key)}/{MANIFEST}", "r") as f:
                    text = f.read()
            return json.loads(text)
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def local_path(self, key: str) -> Path:
        """A local directory with the output's files; fetched into the cache for remote stores."""
        key = safe_key(key)
        if self.is_local:
            path = self._local / key
            if not (path / MANIFEST).is_file():
                raise ArtifactError(f"artifact {key!r} is not complete under {self.root}")
            return path
        remote_manifest = self.manifest(key)
        if remote_manifest is None:
            raise ArtifactError(f"artifact {key!r} is not complete under {self.root}")
        cached = self._local / key
        cached_manifest = cached / MANIFEST
        if cached_manifest.is_file() and json.loads(cached_manifest.read_text()) == remote_manifest:
            return cached
        staging = cached.with_name(f".{cached.name}.fetch-{uuid.uuid4().hex[:8]}")
        staging.parent.mkdir(parents=True, exist_ok=True)
        self._fs.get(self._remote_path(key) + "/", str(staging), recursive=True)
        _replace_dir(staging, cached)
        return cached

    # -- writing -------------------------------------------------------------------------------

    def staging_dir(self, key: str, token: str) -> Path:
        """A fresh local directory to write an output into before `publish`."""
        key = safe_key(key)
        base = self._local / key
        path = base.with_name(f".{base.name}.staging-{safe_key(token)}")
        if path.exists():
            shutil.rmtree(path)
        path.mkdir(parents=True)
        return path

    def publish(self, staging: Path, key: str, manifest: dict[str, Any], *, replace: bool = False) -> bool:
        """Make `staging` the complete output `key`. Returns False when an identical-fingerprint
        output was already complete and `replace` is False (the staging copy is discarded)."""
        key = safe_key(key)
        files = sorted(p.relative_to(staging).as_posix() for p in staging.rglob("*") if p.is_file())
        manifest = {**manifest, "files": [f for f in files if f != MANIFEST]}
        if self.is_local:
            return self._publish_local(staging, key, manifest, replace)
        return self._publish_remote(staging, key, manifest, replace)

    def _publish_local(self, staging: Path, key: str, manifest: dict[str, Any], replace: bool) -> bool:
        _write_atomic(staging / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True))
        final = self._local / key
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():
            if (final / MANIFEST).is_file() and not replace:
                shutil.rmtree(staging, ignore_errors=True)
                return False
        _replace_dir(staging, final)
        return True

    def _publish_remote(self, staging: Path, key: str, manifest: dict[str, Any], replace: bool) -> bool:
        if self.is_complete(key):
            if not replace:
                shutil.rmtree(staging, ignore_errors=True)
                return False
            self._fs.rm(f"{self._remote_path(key)}/{MANIFEST}")
        for rel in manifest["files"]:
            self._fs.makedirs(os.path.dirname(f"{self._remote_path(key)}/{rel}"), exist_ok=True)
            self._fs.put_file(str(staging / rel), f"{self._remote_path(key)}/{rel}")
        with self._fs.open(f"{self._remote_path(key)}/{MANIFEST}", "w") as f:
            f.write(json.dumps(manifest, indent=2, sort_keys=True))
        _replace_dir(staging, self._local / key)
        return True

    def write_file(self, key: str, name: str, data: bytes | str) -> None:
        """One file in a run directory, replaced atomically (reports are rewritten as runs go)."""
        key = safe_key(key)
        name = safe_key(name)
        payload = data.encode() if isinstance(data, str) else data
        if self.is_local:
            _write_atomic(self._local / key / name, payload)
        else:
            self._fs.makedirs(self._remote_path(key), exist_ok=True)
            with self._fs.open(f"{self._remote_path(key)}/{name}", "wb") as f:
                f.write(payload)

    def read_file(self, key: str, name: str) -> bytes | None:
        key, name = safe_key(key), safe_key(name)
        try:
            if self.is_local:
                return (self._local / key / name).read_bytes()
            with self._fs.open(f"{self._remote_path(key)}/{name}", "rb") as f:
                return f.read()
        except FileNotFoundError:
            return None

    def remove(self, key: str) -> None:
        """Delete an output (e.g. the shards of a merged stage); absent is fine."""
        key = safe_key(key)
        if self.is_local:
            shutil.rmtree(self._local / key, ignore_errors=True)
        else:
            if self._fs.exists(self._remote_path(key)):
                self._fs.rm(self._remote_path(key), recursive=True)
            shutil.rmtree(self._local / key, ignore_errors=True)

    def local_root(self) -> Path:
        """The local directory (the root itself, or the cache of a remote store)."""
        return self._local


def _write_atomic(path: Path, data: bytes | str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _replace_dir(src: Path, dst: Path) -> None:
    """Rename `src` to `dst`, moving an existing `dst` aside first and deleting it afterwards."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    trash = None
    if dst.exists():
        trash = dst.with_name(f".{dst.name}.trash-{uuid.uuid4().hex[:8]}")
        os.rename(dst, trash)
    os.rename(src, dst)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)
