"""Loading a received bundle equals loading from disk; the resolved dump reads back the same."""

from __future__ import annotations

import pickle

import pytest
import yaml

from orchestrator.config import (BundleReader, ConfigError, collect_sources, dump_resolved, load,
                                 resolve)


@pytest.fixture
def project(write, tmp_path, monkeypatch):
    write("common/root.yaml", "name: root\nstages:\n  cfgtest_source: {episodes: 3}\n")
    write("configs/base.yaml", "extends: ../common/root.yaml\nstages:\n  cfgtest_model: {epochs: 4}\n")
    write("configs/exp.yaml", """
        extends: base.yaml
        name: exp
        stages:
          cfgtest_merge: {weight: 2.5}
        sweep:
          seed: [1, 2]
    """)
    monkeypatch.chdir(tmp_path)
    return "configs/exp.yaml"


def test_collect_sources_keys_are_relative_to_the_main_file(project, tmp_path):
    main, files = collect_sources(project)
    assert main == "exp.yaml"
    assert set(files) == {"exp.yaml", "base.yaml", "../common/root.yaml"}
    assert files["../common/root.yaml"] == (tmp_path / "common/root.yaml").read_text()


def test_bundle_loading_equals_disk_loading(project, tmp_path, monkeypatch):
    main, files = collect_sources(project)
    disk = resolve(project, overrides=["stages.cfgtest_model.lr=0.5"], sweeps=["stages.cfgtest_source.flag=true,false"])
    monkeypatch.chdir("/")  # the bundle must not need the files
    bundle = resolve(project, overrides=["stages.cfgtest_model.lr=0.5"], sweeps=["stages.cfgtest_source.flag=true,false"],
                     reader=BundleReader(files))
    assert len(disk) == len(bundle) == 4
    for a, b in zip(disk, bundle):
        assert a.experiment == b.experiment and a.point == b.point and a.sources == b.sources
    assert bundle[0].experiment.stage_config("cfgtest_model").epochs == 4


def test_bundle_errors_read_like_disk_errors(project, tmp_path, monkeypatch):
    (tmp_path / "common/root.yaml").write_text("name: root\nstages:\n  cfgtest_source: {episodes: -3}\n")
    _, files = collect_sources(project)
    with pytest.raises(ConfigError) as from_disk:
        resolve(project)
    monkeypatch.chdir("/")
    with pytest.raises(ConfigError) as from_bundle:
        resolve(project, reader=BundleReader(files))
    assert str(from_disk.value) == str(from_bundle.value)
    assert str(from_bundle.value).startswith("common/root.yaml:3: stages.cfgtest_source.episodes:")

    del files["base.yaml"]
    with pytest.raises(ConfigError) as missing:
        resolve(project, reader=BundleReader(files))
    assert str(missing.value) == "configs/exp.yaml:1: extends: extended file not found: configs/base.yaml"


def test_dump_resolved_round_trips(project, tmp_path):
    for run in resolve(project, overrides=["stages.cfgtest_source.label=yes", "stages.cfgtest_source.scale=.inf",
                                           "stages.cfgtest_model.optim.betas=[0.1, 0.2]"]):
        text = dump_resolved(run.experiment)
        assert set(yaml.safe_load(text)) == {"name", "description", "seed", "stages"}  # no extends, no sweep
        assert "episodes: 3" in text and "weight: 2.5" in text and "retries: 2" in text  # defaults written out
        out = tmp_path / f"resolved-{run.experiment.seed}.yaml"
        out.write_text(text)
        again = load(out)
        assert again == run.experiment
        assert again.stage_config("cfgtest_source").label == "yes"
        assert again.inputs_of("cfgtest_merge") == run.experiment.inputs_of("cfgtest_merge") == {
            "parts": ["cfgtest_model"], "extra": []}


def test_config_error_pickles_with_its_problems(project, tmp_path):
    with pytest.raises(ConfigError) as e:
        load(project)
    clone = pickle.loads(pickle.dumps(e.value))
    assert clone.problems == e.value.problems and str(clone) == str(e.value)
