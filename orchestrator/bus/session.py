"""Opening zenoh sessions the way this project needs them.

Multicast scouting is always off: who talks to whom is given by explicit endpoints, which keeps
test buses on random loopback ports isolated and deployments predictable. The orchestrator runs
as a router because plain peers do not relay for third parties; workers and command-line tools
are clients of it. A client session cannot open while its router is down, so `open_session`
retries for a while (workers may start before the orchestrator); once open, a client reconnects
by itself when the router restarts.
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Sequence

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def make_config(
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
) -> zenoh.Config:
    """A zenoh config; `config_file` (zenoh's own JSON5 format, e.g. for TLS or user/password
    authentication) is the base and the explicit arguments are applied on top."""
    if mode not in ("router", "peer", "client"):
        raise ValueError(f"zenoh mode must be router, peer or client, got {mode!r}")
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # A peer listens nowhere unless told (zenoh's default is every interface), and learns no
    # other peers through gossip: workers and clients talk to the orchestrator's router only.
    if listen or mode != "router":
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if mode == "peer":
        conf.insert_json5("scouting/gossip/enabled", "false")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def open_session(
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    wait_s: float = 0.0,
    retry_s: float = 0.25,
) -> zenoh.Session:
    """Open a session; for `wait_s` seconds, keep retrying while no endpoint answers."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return zenoh.open(make_config(mode, listen, connect, config_file))
        except zenoh.ZError as e:
            if time.monotonic() >= deadline:
                raise OrchestratorUnreachable(f"cannot reach {', '.join(connect) or 'any zenoh endpoint'} ({mode} mode): {e}") from None
            time.sleep(retry_s)


class OrchestratorUnreachable(RuntimeError):
    """Nobody answers on the bus: the router is down or the endpoint is wrong."""


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A `tcp/host:port` endpoint on a port that was free a moment ago (for embedded runs and tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"
