"""Shutting bus entities down: what every component's stop() relies on."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import pytest

from orchestrator.bus.session import (ConnectStopped, ZenohConfigError, free_tcp_endpoint, load_config_file, open_session,
                                      undeclare_all)

from tests.service.harness import wait_for


def test_undeclare_all_withdraws_everything_even_past_one_undeclared_already():
    endpoint = free_tcp_endpoint()
    router = open_session("router", listen=[endpoint])
    watcher = open_session("client", connect=[endpoint], wait_s=10)
    try:
        alive: set[str] = set()

        def on_token(sample) -> None:
            key = str(sample.key_expr)
            (alive.add if str(sample.kind).endswith("PUT") else alive.discard)(key)

        sub = watcher.liveliness().declare_subscriber("test/**", on_token, history=True)
        entities = [router.liveliness().declare_token("test/a"), router.declare_subscriber("test/data", lambda _: None),
                    router.liveliness().declare_token("test/b")]
        wait_for(lambda: alive == {"test/a", "test/b"}, timeout=10, what="both tokens seen")

        undeclare_all(entities)
        assert entities == []
        wait_for(lambda: not alive, timeout=10, what="both tokens withdrawn")

        # One of them undeclared already (zenoh raises for it): the others are still undeclared.
        late = [router.liveliness().declare_token("test/c"), router.liveliness().declare_token("test/d")]
        wait_for(lambda: alive == {"test/c", "test/d"}, timeout=10, what="the late tokens seen")
        late[1].undeclare()
        undeclare_all(late)
        assert late == []
        wait_for(lambda: not alive, timeout=10, what="the late tokens withdrawn")
        sub.undeclare()
    finally:
        watcher.close()
        router.close()


def test_a_wait_for_an_endpoint_ends_when_it_is_stopped():
    stop = threading.Event()
    threading.Timer(0.5, stop.set).start()
    started = time.monotonic()
    with pytest.raises(ConnectStopped, match="stopped while waiting for tcp/127.0.0.1"):
        open_session("client", connect=[free_tcp_endpoint()], wait_s=120, stop=stop)
    assert time.monotonic() - started < 60  # the wait was 120 s


def test_a_worker_waiting_for_its_orchestrator_exits_on_sigterm(tmp_path):
    """Before, its handler only set a flag that nothing read until the 300 s wait was over."""
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "worker", "--connect", free_tcp_endpoint(),
                             "--artifacts", str(tmp_path)], stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:
            if "connecting to" in line:
                break
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
        assert "stopped while waiting for" in proc.stderr.read()
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.parametrize("text,message", [
    ("{ nope", ":1:1: expected array, boolean, null, number, object, or string"),
    ('{ mode: "client", nope: 1 }', ":1:19: unknown field `nope`, expected one of `id`, "),
    ('{\n  transport: { auth: { usrpwd: { user: 3 } } }\n}', ":2:40: invalid type: integer `3`, expected a string"),
])
def test_a_broken_zenoh_config_is_told_by_line_and_column(tmp_path, text, message):
    path = tmp_path / "zenoh.json5"
    path.write_text(text)
    with pytest.raises(ZenohConfigError) as e:
        load_config_file(str(path))
    assert str(e.value).startswith(f"zenoh config {path}{message}") and " at /" not in str(e.value)
