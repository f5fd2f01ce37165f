"""Artifact publication: atomic, complete-or-absent, safe keys, on disk and through fsspec."""

from __future__ import annotations

import json

import pytest

from orchestrator.store.artifacts import MANIFEST, ArtifactError, ArtifactStore, safe_key, stage_key


@pytest.mark.parametrize("bad", ["/etc/passwd", "../x", "stages/../../x", "a/./b", "", "stages/a b", "stages/x;rm"])
def test_unsafe_keys_are_refused(bad):
    with pytest.raises(ArtifactError):
        safe_key(bad)


def test_publish_is_complete_or_absent(tmp_path):
    store = ArtifactStore(tmp_path / "a")
    key = stage_key("kind", "abc")
    staging = store.staging_dir(key, "job-1")
    (staging / "data.bin").write_bytes(b"x" * 10)
    assert not store.is_complete(key)
    with pytest.raises(ArtifactError, match="not complete"):
        store.local_path(key)
    assert store.publish(staging, key, {"metrics": {"n": 1}})
    assert store.is_complete(key)
    assert store.manifest(key)["files"] == ["data.bin"]
    assert (store.local_path(key) / "data.bin").read_bytes() == b"x" * 10
    assert not staging.exists()


def test_a_second_publish_keeps_the_first_unless_replacing(tmp_path):
    store = ArtifactStore(tmp_path / "a")
    key = stage_key("kind", "abc")
    for token, payload, replace, kept in (("1", b"first", False, True), ("2", b"second", False, False),
                                          ("3", b"third", True, True)):
        staging = store.staging_dir(key, token)
        (staging / "f").write_bytes(payload)
        assert store.publish(staging, key, {"token": token}, replace=replace) is kept
    assert (store.local_path(key) / "f").read_bytes() == b"third"
    assert sorted(p.name for p in (tmp_path / "a" / "stages").iterdir()) == ["kind-abc"]


def test_a_crash_before_publish_leaves_nothing_that_looks_complete(tmp_path):
    store = ArtifactStore(tmp_path / "a")
    key = stage_key("kind", "abc")
    staging = store.staging_dir(key, "dead-worker")
    (staging / "half.bin").write_bytes(b"half")
    # the worker died here; a fresh attempt gets a fresh staging directory and publishes
    assert not store.is_complete(key)
    retry = store.staging_dir(key, "retry")
    (retry / "whole.bin").write_bytes(b"whole")
    store.publish(retry, key, {})
    assert store.manifest(key)["files"] == ["whole.bin"]


def test_an_fsspec_root_uploads_files_first_and_the_manifest_last(tmp_path):
    remote = tmp_path / "remote"
    store = ArtifactStore(f"local://{remote}", cache_dir=tmp_path / "cache")
    assert not store.is_local
    key = stage_key("kind", "fp")
    staging = store.staging_dir(key, "t")
    (staging / "sub").mkdir()
    (staging / "sub" / "x.json").write_text(json.dumps([1, 2]))
    assert store.publish(staging, key, {"metrics": {"ok": True}})
    assert (remote / key / MANIFEST).is_file() and (remote / key / "sub" / "x.json").is_file()
    other = ArtifactStore(f"local://{remote}", cache_dir=tmp_path / "cache2")
    assert other.is_complete(key)
    fetched = other.local_path(key)
    assert json.loads((fetched / "sub" / "x.json").read_text()) == [1, 2]
    assert other.manifest(key)["metrics"] == {"ok": True}
    other.write_file("runs/r1", "report.json", "{}")
    assert (remote / "runs" / "r1" / "report.json").read_text() == "{}"
