"""Opening zenoh sessions the way this project needs them.

Multicast scouting is always off: who talks to whom is given by explicit endpoints, which keeps
test buses on random loopback ports isolated and deployments predictable. The orchestrator runs
as a router because plain peers do not relay for third parties; workers and command-line tools
are clients of it. A client session cannot open while its router is down, so `open_session`
retries for a while (workers may start before the orchestrator); once open, a client reconnects
by itself when the router restarts.

Authentication and TLS come from zenoh's own JSON5 configuration (`--zenoh-config FILE`, see
README "Running across machines"): a router whose file names a `transport/auth/usrpwd/
dictionary_file` accepts only sessions that present one of its user/password pairs; any other
session cannot open at all, which `open_session` reports as `OrchestratorUnreachable` (with a hint
at the credentials) once its wait is over. A config file that zenoh cannot read or parse is a
`ZenohConfigError` at once, never retried.
"""

from __future__ import annotations

import json
import re
import socket
import threading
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
    conf = load_config_file(config_file) if config_file else zenoh.Config()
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


def load_config_file(path: str) -> zenoh.Config:
    """zenoh's own JSON5 config file; a clear `ZenohConfigError` when it is missing or invalid
    (zenoh checks every key: a misspelt one is an error, not silently ignored)."""
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as e:
        raise ZenohConfigError(f"zenoh config {path}{_config_problem(e)}") from None


#: How zenoh tells where its config is wrong: serde's message with its location (a key or type
#: it rejects), or json5's caret diagram (text it cannot parse).
_SERDE_PROBLEM = re.compile(r'msg: "(?P<msg>.*?)", location: Some\(Location \{ line: (?P<line>\d+), column: (?P<col>\d+)')
_JSON5_AT = re.compile(r"-->\s*(?P<line>\d+):(?P<col>\d+)")
_JSON5_PROBLEM = re.compile(r"^\s*= (?P<msg>.*)$", re.MULTILINE)


def _config_problem(e: BaseException) -> str:
    """``:line:col: message`` where zenoh says where, else ``: its first line``."""
    text = str(e)
    serde = _SERDE_PROBLEM.search(text)
    at, problem = _JSON5_AT.search(text), _JSON5_PROBLEM.search(text)
    if serde:
        return f":{serde['line']}:{serde['col']}: {serde['msg']}"
    if at and problem:
        return f":{at['line']}:{at['col']}: {problem['msg'].split(' at /')[0].strip()}"
    return f": {_first_line(e)}"


def auth_summary(config_file: str | None) -> str:
    """What the config file sets up for authentication, for messages (never the secrets)."""
    if not config_file:
        return "no authentication configured"
    conf = load_config_file(config_file)
    parts = []
    usrpwd = json.loads(conf.get_json("transport/auth/usrpwd"))
    if usrpwd.get("user"):
        parts.append(f"user {usrpwd['user']!r}")
    if usrpwd.get("dictionary_file"):
        parts.append(f"user/password dictionary {usrpwd['dictionary_file']}")
    tls = json.loads(conf.get_json("transport/link/tls"))
    if any(v for k, v in tls.items() if k.endswith(("certificate", "private_key")) and v):
        parts.append("TLS")
    return ", ".join(parts) or "no authentication configured"


def open_session(
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    wait_s: float = 0.0,
    retry_s: float = 0.25,
    stop: threading.Event | None = None,
) -> zenoh.Session:
    """Open a session; for `wait_s` seconds, keep retrying while no endpoint answers. Setting
    `stop` ends the wait (`ConnectStopped`): a worker told to shut down while its orchestrator is
    not up yet exits at once instead of after the whole wait."""
    make_config(mode, listen, connect, config_file)  # config mistakes fail now, not after wait_s
    deadline = time.monotonic() + wait_s
    stop = stop if stop is not None else threading.Event()
    while True:
        if stop.is_set():
            raise ConnectStopped(f"stopped while waiting for {', '.join(connect) or 'a zenoh endpoint'}")
        try:
            return zenoh.open(make_config(mode, listen, connect, config_file))
        except zenoh.ZError as e:
            if time.monotonic() >= deadline:
                if mode == "router":
                    raise OrchestratorUnreachable(f"cannot open a zenoh router listening on {', '.join(listen) or 'the default endpoints'}: "
                                                  f"{_first_line(e)}") from None
                hint = (f"; the router may also have refused this session's credentials ({auth_summary(config_file)}, "
                        f"from {config_file})" if config_file else
                        "; if the router requires authentication, pass its credentials with --zenoh-config FILE")
                raise OrchestratorUnreachable(f"cannot reach {', '.join(connect) or 'any zenoh endpoint'} ({mode} mode, "
                                              f"waited {wait_s:.0f} s): {_first_line(e)}{hint}") from None
            stop.wait(retry_s)


def undeclare_all(entities: list) -> None:
    """Undeclare subscribers, queryables and liveliness tokens, newest first, and empty the list.
    zenoh raises for an entity undeclared already; at shutdown that is no reason to leave the
    rest declared."""
    while entities:
        try:
            entities.pop().undeclare()
        except zenoh.ZError:
            pass


def _first_line(e: BaseException) -> str:
    """zenoh's messages end in the Rust source location; keep what a user can act on."""
    text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return text.split(" at /")[0].strip()


class ConnectStopped(RuntimeError):
    """`open_session`'s wait for an endpoint was stopped before any answered."""


class OrchestratorUnreachable(RuntimeError):
    """Nobody answers on the bus: the router is down, the endpoint is wrong, or the router
    refused this session's credentials (zenoh does not tell these apart)."""


class ZenohConfigError(ValueError):
    """The zenoh config file cannot be used: missing, not JSON5, or with a key zenoh rejects."""


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A `tcp/host:port` endpoint on a port that was free a moment ago (for embedded runs and tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"
