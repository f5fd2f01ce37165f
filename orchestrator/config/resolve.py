"""From a file name plus command-line arguments to validated experiments, one per sweep point.

Order matters and is fixed here: compose the `extends` chain, take the `sweep:` block out, apply
overrides, then for each point of the sweep product apply its values and validate. A command-line
override of a key the file sweeps ends that sweep: the command line beats the file.
"""

from __future__ import annotations

import copy
import itertools
import os
from dataclasses import dataclass, field
from typing import Any, Iterable

from pydantic import ValidationError

from orchestrator.config.compose import Tree, Where, load_tree
from orchestrator.config.errors import ConfigError, Problem
from orchestrator.config.messages import problems_from
from orchestrator.config.overrides import Assignment, apply_all, check_key, cli_sweep, override
from orchestrator.config.schema import Experiment, experiment_model
from orchestrator.config.sources import DiskReader, Reader, display_name, split_main

MAX_RUNS = 1000


@dataclass(frozen=True)
class ResolvedExperiment:
    """One run of a (possibly swept) experiment: the experiment, its sweep point (dotted key ->
    value, empty without sweeps) and the texts of the files it was built from."""

    experiment: Experiment
    point: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)


def _where_in(marks: dict[str, Where], default: Where):
    def where(key: str) -> Where:
        parts = key.split(".")
        for n in range(len(parts), 0, -1):
            hit = marks.get(".".join(parts[:n]))
            if hit is not None:
                return hit
        return default
    return where


def validate(data: dict, marks: dict[str, Where], main: str) -> Experiment:
    model = experiment_model()
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise ConfigError(problems_from(e, model, data, _where_in(marks, (main, None)))) from None
    except RecursionError:
        raise ConfigError.one(main, None, "", "config nested too deeply") from None


def _sweep_block(tree: Tree, main: str) -> dict[str, list[Assignment]]:
    raw = tree.data.pop("sweep", None)
    # The sweep block's marks leave the config's: its keys are dotted keys, not nested ones.
    marks = {k: tree.marks.pop(k) for k in list(tree.marks) if k == "sweep" or k.startswith("sweep.")}
    at = marks.get("sweep", (main, None))
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError.one(at[0], at[1], "sweep", "expected a mapping of dotted key -> list of values")
    dims: dict[str, list[Assignment]] = {}
    problems = []
    for key, values in raw.items():
        here = marks.get(f"sweep.{key}", at)
        if not isinstance(values, list) or not values:
            problems.append(Problem(here[0], here[1], f"sweep.{key}", "expected a non-empty list of values"))
            continue
        if not key or any(not p for p in key.split(".")):
            problems.append(Problem(here[0], here[1], f"sweep.{key}", "expected a dotted key such as stages.dynamics.lr"))
            continue
        dims[key] = [Assignment(key, marks.get(f"sweep.{key}.{i}", here), value=v) for i, v in enumerate(values)]
    if problems:
        raise ConfigError(problems)
    return dims


def _compose(path: str | os.PathLike[str], reader: Reader) -> tuple[Tree, str]:
    tree = load_tree(path, reader)
    base, main = split_main(path)
    return tree, display_name(base, main)


def _expand(tree: Tree, main: str, overrides: Iterable[str], sweeps: Iterable[str]) -> list[ResolvedExperiment]:
    model = experiment_model()
    block = _sweep_block(tree, main)
    fixed = [override(o) for o in overrides]
    cli: dict[str, list[Assignment]] = {}
    problems: list[Problem] = []
    for arg in sweeps:
        key, values = cli_sweep(arg)
        if key in cli:
            problems.append(Problem(values[0].where[0], None, key, "swept twice on the command line"))
        cli[key] = values
    fixed_keys = {a.key for a in fixed}
    for key in fixed_keys & set(cli):
        problems.append(Problem(f"command line: --sweep {key}=...", None, key, "both set with key=value and swept"))
    if problems:
        raise ConfigError(problems)
    dims = {k: v for k, v in block.items() if k not in fixed_keys}
    dims.update(cli)

    data, marks = tree.data, tree.marks
    apply_all(model, data, marks, fixed)
    for values in dims.values():  # unknown sweep keys: report once, not once per point
        try:
            check_key(model, values[0], data)
        except ConfigError as e:
            problems.extend(e.problems)
    if problems:
        raise ConfigError(problems)
    runs = 1
    for values in dims.values():
        runs *= len(values)
    if runs > MAX_RUNS:
        raise ConfigError.one(main, None, "sweep", f"the sweep expands to {runs} runs (at most {MAX_RUNS})")

    out: list[ResolvedExperiment] = []
    for combo in itertools.product(*dims.values()):
        run_data, run_marks = copy.deepcopy(data), dict(marks)
        try:
            applied = apply_all(model, run_data, run_marks, list(combo))
            experiment = validate(run_data, run_marks, main)
        except ConfigError as e:
            problems.extend(p for p in e.problems if p not in problems)
            continue
        point = {a.key: applied[a.key] for a in combo}
        out.append(ResolvedExperiment(experiment, point, dict(tree.sources)))
    if problems:
        raise ConfigError(problems)
    return out


def resolve(path: str | os.PathLike[str], overrides: Iterable[str] = (), sweeps: Iterable[str] = (),
            reader: Reader | None = None) -> list[ResolvedExperiment]:
    """Every run an experiment file asks for: one, or one per point of its sweeps."""
    tree, main = _compose(path, reader or DiskReader())
    return _expand(tree, main, overrides, sweeps)


def load(path: str | os.PathLike[str], overrides: Iterable[str] = (),
         reader: Reader | None = None) -> Experiment:
    """Exactly one experiment; a file with a `sweep:` block is an error here."""
    tree, main = _compose(path, reader or DiskReader())
    if "sweep" in tree.data:
        at = tree.marks.get("sweep", (main, None))
        raise ConfigError.one(at[0], at[1], "sweep", "this file sweeps over several runs; "
                              "load one with overrides or resolve all of them")
    return _expand(tree, main, overrides, ())[0].experiment
