from __future__ import annotations

import pytest

from orchestrator.bus.session import free_tcp_endpoint
from orchestrator.service import Orchestrator

from tests.service.harness import Bus, orchestrator_settings


@pytest.fixture
def endpoint() -> str:
    return free_tcp_endpoint()


@pytest.fixture
def orchestrator(tmp_path, endpoint):
    orch = Orchestrator(orchestrator_settings(endpoint, tmp_path / "artifacts")).start()
    yield orch
    orch.stop()


@pytest.fixture
def bus(tmp_path, endpoint):
    b = Bus(endpoint, tmp_path / "artifacts", tmp_path / "logs")
    yield b
    b.close()
