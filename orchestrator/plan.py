"""From a validated experiment to a DAG of stages with fingerprints.

A fingerprint names an output by everything it depends on: the stage kind, its resolved config
(minus execution-only fields), the experiment seed, the fingerprints of its inputs, and the code
version of the stage. Two stages anywhere, in any run, with the same fingerprint are the same
work.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from workers.stages import registry
from workers.stages.base import Stage, StageConfig


class PlanError(ValueError):
    pass


@dataclass(frozen=True)
class StageNode:
    name: str
    kind: str
    config: dict[str, Any]
    inputs: dict[str, list[str]]
    retries: int
    fingerprint: str
    seed: int
    deps: tuple[str, ...] = field(default=())

    def stage(self) -> Stage:
        cls = registry.get(self.kind)
        return cls(cls.Config.model_validate(self.config), seed=self.seed)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "config": self.config,
            "inputs": self.inputs,
            "retries": self.retries,
            "fingerprint": self.fingerprint,
            "seed": self.seed,
            "deps": list(self.deps),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> StageNode:
        return cls(**{**data, "deps": tuple(data["deps"])})


@dataclass(frozen=True)
class Plan:
    name: str
    nodes: dict[str, StageNode]  # topological order

    def order(self) -> list[str]:
        return list(self.nodes)


def fingerprint(kind: str, config: StageConfig, seed: int, input_fps: dict[str, list[str]]) -> str:
    excluded = type(config).execution_only
    payload = {
        "kind": kind,
        "config": config.model_dump(mode="json", exclude=set(excluded)),
        "seed": seed,
        "inputs": input_fps,
        "code": registry.code_version(kind),
    }
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def make_plan(experiment: Any, only: list[str] | None = None) -> Plan:
    """`only` keeps just those stages and what they need (transitively)."""
    names = list(experiment.stages)
    inputs = {n: experiment.inputs_of(n) for n in names}
    deps = {n: sorted({u for ups in inputs[n].values() for u in ups}) for n in names}

    wanted = set(names)
    if only:
        unknown = [s for s in only if s not in experiment.stages]
        if unknown:
            raise PlanError(f"--only names unknown stage(s) {', '.join(unknown)}; stages are: {', '.join(names)}")
        wanted = set()
        todo = list(only)
        while todo:
            n = todo.pop()
            if n not in wanted:
                wanted.add(n)
                todo.extend(deps[n])

    order: list[str] = []
    state: dict[str, int] = {}

    def visit(n: str, chain: list[str]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise PlanError(f"stage dependency cycle: {' -> '.join(chain + [n])}")
        state[n] = 1
        for d in deps[n]:
            visit(d, chain + [n])
        state[n] = 2
        order.append(n)

    for n in names:
        if n in wanted:
            visit(n, [])

    nodes: dict[str, StageNode] = {}
    for n in order:
        block = experiment.stages[n]
        config = experiment.stage_config(n)
        input_fps = {slot: [nodes[u].fingerprint for u in ups] for slot, ups in sorted(inputs[n].items())}
        nodes[n] = StageNode(
            name=n,
            kind=block.kind,
            config=config.model_dump(mode="json"),
            inputs=inputs[n],
            retries=block.retries,
            fingerprint=fingerprint(block.kind, config, experiment.seed, input_fps),
            seed=experiment.seed,
            deps=tuple(deps[n]),
        )
    return Plan(name=experiment.name, nodes=nodes)
