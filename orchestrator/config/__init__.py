"""Experiment configs: YAML files validated against a schema built from the stage registry.

`resolve` is the one entry point the CLI and the orchestrator need; the rest are its pieces.
"""

from __future__ import annotations

import os

from orchestrator.config.compose import load_tree
from orchestrator.config.dump import dump_resolved
from orchestrator.config.editor_schema import json_schema
from orchestrator.config.errors import ConfigError, Problem
from orchestrator.config.resolve import ResolvedExperiment, load, resolve
from orchestrator.config.schema import Experiment, StageBlock, experiment_model
from orchestrator.config.sources import BundleReader, DiskReader, Reader, split_main


def collect_sources(path: str | os.PathLike[str]) -> tuple[str, dict[str, str]]:
    """The main file's name and the texts of it and every file it extends, keyed relative to
    its directory: what a client sends so a remote orchestrator can `resolve` with a
    `BundleReader` (pass it the same `path` to get the same file names in messages)."""
    tree = load_tree(path, DiskReader())
    return split_main(path)[1], dict(tree.sources)


__all__ = [
    "BundleReader", "ConfigError", "DiskReader", "Experiment", "Problem", "Reader",
    "ResolvedExperiment", "StageBlock", "collect_sources", "dump_resolved", "experiment_model",
    "json_schema", "load", "resolve",
]
