"""Shared, expensive pieces of the Panda tests: one placo planner per session, real zenoh buses."""

from __future__ import annotations

import contextlib

import pytest

from orchestrator.bus.session import free_tcp_endpoint, open_session


@pytest.fixture(scope="session")
def planner():
    from workers.panda.planner import ActionPlanner

    return ActionPlanner()


@pytest.fixture(scope="session")
def kin(planner):
    return planner.kin


@pytest.fixture
def bus_endpoint() -> str:
    return free_tcp_endpoint()


@pytest.fixture
def bus(bus_endpoint):
    """A router on a random loopback port and two client sessions of it: (driver side, executor side)."""
    with contextlib.ExitStack() as stack:
        stack.enter_context(open_session("router", listen=[bus_endpoint]))
        driver_side = stack.enter_context(open_session("client", connect=[bus_endpoint], wait_s=5.0))
        executor_side = stack.enter_context(open_session("client", connect=[bus_endpoint], wait_s=5.0))
        yield driver_side, executor_side
