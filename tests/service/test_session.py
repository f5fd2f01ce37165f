"""Shutting bus entities down: what every component's stop() relies on."""

from __future__ import annotations

from orchestrator.bus.session import free_tcp_endpoint, open_session, undeclare_all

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
