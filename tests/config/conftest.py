"""Small stage kinds for the config tests (named cfgtest_* so other suites' kinds don't clash)."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Literal

import pytest
from pydantic import BaseModel, ConfigDict, Field

from workers.stages.base import Input, Stage, StageConfig
from workers.stages.registry import register


class _NoRun(Stage):
    def run(self, ctx):
        raise NotImplementedError


@register
class CfgtestSource(_NoRun):
    kind = "cfgtest_source"

    class Config(StageConfig):
        episodes: int = Field(10, ge=1)
        label: str = "src"
        scale: float = 1.0
        flag: bool = False
        sizes: list[int] = [1, 2]
        threshold: float | list[float] = 0.5
        mode: Literal["fast", "slow"] = "fast"
        device: str | None = None


class Optim(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str = "adam"
    betas: tuple[float, float] = (0.9, 0.999)


@register
class CfgtestModel(_NoRun):
    kind = "cfgtest_model"
    inputs = {"data": Input(default="cfgtest_source")}

    class Config(StageConfig):
        epochs: int = Field(3, ge=1)
        lr: float = Field(1e-3, gt=0)
        optim: Optim = Optim()
        tags: dict[str, int] = {}


@register
class CfgtestMerge(_NoRun):
    kind = "cfgtest_merge"
    inputs = {"parts": Input(default="cfgtest_model", many=True),
              "extra": Input(default="cfgtest_extra", optional=True)}

    class Config(StageConfig):
        weight: float = 1.0


@register
class CfgtestNeeds(_NoRun):
    kind = "cfgtest_needs"
    inputs = {"src": Input()}

    class Config(StageConfig):
        pass


@pytest.fixture
def write(tmp_path: Path):
    """write("a/b.yaml", text) -> path of the written file under tmp_path."""
    def _write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text).lstrip("\n"))
        return path
    return _write
