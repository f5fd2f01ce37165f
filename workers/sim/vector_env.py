"""Several environments of one task, each in its own subprocess, stepped as a batch.

A pick-and-place step is seconds of physics on one core; training code that waits on one
environment at a time leaves the other cores idle. Here every command goes to all subprocesses
first and the answers are collected after, so the environments simulate at the same time.

Subprocesses start with the ``spawn`` context (never ``fork``: the parent may hold torch threads,
GL contexts or zenoh sessions), get the task config as JSON and build their own environment.
A subprocess that fails sends its traceback back; the parent raises it as `VectorEnvError`.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from workers.sim.config import parse_task_config
from workers.sim.env import AnyTaskConfig, make_env
from workers.sim.variants import TaskVariant, VariantSampler


class VectorEnvError(RuntimeError):
    """A subprocess environment failed; the message carries its traceback."""


@dataclass(frozen=True)
class EnvSpec:
    """What the parent needs to know of the environments before the first step."""

    horizon: int
    action_dim: int
    #: Rows of ``particles`` that make up the low-dimensional state's object part, so a state
    #: can be rebuilt from logged particles and pickers: particles[ids] ravelled, then pickers.
    key_point_ids: tuple[int, ...]


@dataclass(frozen=True)
class EnvResult:
    """One environment's answer to a reset or a step."""

    observation: dict[str, np.ndarray]
    reward: float
    last: bool
    step: int
    performance: float
    normalized_performance: float
    initial_performance: float


def _key_point_ids(env) -> tuple[int, ...]:
    """The particle rows equal to the task's key points (cloth corners are particles, box centres are the
    particles themselves)."""
    particles = env.task.objects(env.physics)
    ids = []
    for point in env.task.key_points(env.physics):
        matches = np.flatnonzero(np.all(particles == point, axis=1))
        if len(matches) == 0:
            raise ValueError(f"key point {point} of task {env.task.cfg.task} is not one of its particles")
        ids.append(int(matches[0]))
    return tuple(ids)


def _result(env, ts) -> EnvResult:
    return EnvResult(
        observation={k: np.asarray(v) for k, v in ts.observation.items()},
        reward=float(ts.reward) if ts.reward is not None else 0.0,
        last=bool(ts.last()),
        step=env.step_count,
        performance=env.performance(),
        normalized_performance=env.normalized_performance(),
        initial_performance=env.initial_performance,
    )


def _serve(conn: Connection, config_json: str, num_pickers: int, seed: int) -> None:
    """The subprocess: build the environment, then answer commands until ``close``."""
    try:
        env = make_env(parse_task_config(json.loads(config_json)), num_pickers, seed)
    except Exception:
        conn.send(("error", traceback.format_exc()))
        conn.close()
        return
    try:
        conn.send(("ok", EnvSpec(horizon=env.horizon, action_dim=6 * num_pickers, key_point_ids=_key_point_ids(env))))
        while True:
            command, payload = conn.recv()
            if command == "close":
                break
            try:
                if command == "reset":
                    variant, prefix = payload
                    ts = env.reset(TaskVariant.model_validate(variant))
                    for action in prefix:
                        ts = env.step(np.asarray(action, dtype=np.float64))
                    conn.send(("ok", _result(env, ts)))
                elif command == "step":
                    conn.send(("ok", _result(env, env.step(np.asarray(payload, dtype=np.float64)))))
                else:
                    conn.send(("error", f"unknown command {command!r}"))
            except Exception:
                conn.send(("error", traceback.format_exc()))
    except (EOFError, KeyboardInterrupt):
        pass  # the parent went away: nothing left to answer
    finally:
        env.close()
        conn.close()


class VectorEnv:
    """``num_envs`` environments of one task config; use as a context manager (or call `close`)."""

    def __init__(self, task_config: AnyTaskConfig, num_pickers: int, num_envs: int = 2, seed: int = 0,
                 start_timeout_s: float = 120.0):
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.task_config = task_config
        self.num_pickers = num_pickers
        self.num_envs = num_envs
        self.sampler = VariantSampler(task_config, seed)
        context = mp.get_context("spawn")
        self._conns: list[Connection] = []
        self._procs: list[mp.process.BaseProcess] = []
        self._closed = False
        config_json = task_config.model_dump_json()
        try:
            for i in range(num_envs):
                parent, child = context.Pipe()
                proc = context.Process(target=_serve, args=(child, config_json, num_pickers, seed),
                                       name=f"vector-env-{i}", daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            specs = self._gather(range(num_envs), timeout_s=start_timeout_s)
        except BaseException:
            self.close()
            raise
        self.spec: EnvSpec = specs[0]

    def __enter__(self) -> VectorEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _gather(self, indices, timeout_s: float | None = None) -> list[Any]:
        out, errors = [], []
        for i in indices:
            conn = self._conns[i]
            if timeout_s is not None and not conn.poll(timeout_s):
                raise VectorEnvError(f"environment {i} did not answer within {timeout_s:.0f} s")
            try:
                status, payload = conn.recv()
            except EOFError:
                raise VectorEnvError(f"environment {i} exited (exit code {self._procs[i].exitcode})") from None
            if status != "ok":
                errors.append(f"environment {i}:\n{payload}")
            out.append(payload)
        if errors:
            raise VectorEnvError("\n".join(errors))
        return out

    def reset(self, variants: list[TaskVariant], prefixes: list[np.ndarray] | None = None,
              indices: list[int] | None = None) -> list[EnvResult]:
        """Start an episode in each of these environments (default: all) from its variant, first
        replaying ``prefixes[j]`` (t, A) actions when given: the result is then state t of the
        episode, ``step == t``."""
        indices = list(range(self.num_envs)) if indices is None else list(indices)
        if len(variants) != len(indices):
            raise ValueError(f"{len(variants)} variants for {len(indices)} environments")
        prefixes = [np.zeros((0, self.spec.action_dim))] * len(indices) if prefixes is None else prefixes
        for i, variant, prefix in zip(indices, variants, prefixes):
            self._conns[i].send(("reset", (variant.model_dump(mode="json"), np.asarray(prefix, dtype=np.float64))))
        return self._gather(indices)

    def step(self, actions: np.ndarray, indices: list[int] | None = None) -> list[EnvResult]:
        """One action per environment (rows of ``actions``), simulated in parallel."""
        indices = list(range(self.num_envs)) if indices is None else list(indices)
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (len(indices), self.spec.action_dim):
            raise ValueError(f"actions must have shape ({len(indices)}, {self.spec.action_dim}), got {actions.shape}")
        for i, action in zip(indices, actions):
            self._conns[i].send(("step", action))
        return self._gather(indices)

    def close(self, timeout_s: float = 10.0) -> None:
        """Ask every subprocess to stop; terminate those that do not within ``timeout_s``."""
        if self._closed:
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout_s)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout_s)
        for conn in self._conns:
            conn.close()
