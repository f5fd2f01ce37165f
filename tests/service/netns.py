"""Hosts made of Linux network namespaces on this one machine, for the across-machines tests.

`Hosts(n)` makes namespaces `<tag>h0` ... `<tag>h<n-1>` (the tag is pid-based, so parallel test
runs never collide). h0 holds a bridge with address 10.99.0.1/24; every other host i is joined to
it by a veth pair (`eth0` on its side, 10.99.0.(10+i)/24). Everything lives inside the
namespaces: the root namespace's interfaces and routes are never touched, and deleting the
namespaces removes every link. `cut(i)` takes host i's link down, so its packets vanish without a
reset (a cable pulled, not a process killed).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from pathlib import Path

SUBNET = "10.99.0"


def unavailable_reason() -> str | None:
    """Why namespaces cannot be made here, or None when they can."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (run the tests as root)"
    probe = f"mlfdprobe{os.getpid()}{uuid.uuid4().hex[:4]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip() or r.returncode}"
    try:
        r = subprocess.run(["ip", "netns", "exec", probe, "ip", "link", "add", "b0", "type", "bridge"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            return f"cannot create a bridge inside a network namespace: {r.stderr.strip()}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {r.stderr.strip()}")


class Hosts:
    def __init__(self, n: int):
        self.tag = f"mlfd{os.getpid()}{uuid.uuid4().hex[:4]}"
        self.names = [f"{self.tag}h{i}" for i in range(n)]
        self._made: list[str] = []
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        for name in self.names:
            _ip("netns", "add", name)
            self._made.append(name)
            self.run(name, "ip", "link", "set", "lo", "up")
        hub = self.names[0]
        self.run(hub, "ip", "link", "add", "br0", "type", "bridge")
        self.run(hub, "ip", "addr", "add", f"{self.address(0)}/24", "dev", "br0")
        self.run(hub, "ip", "link", "set", "br0", "up")
        for i, name in enumerate(self.names[1:], start=1):
            # both ends made directly inside their namespaces: no name in the root namespace
            _ip("link", "add", "eth0", "netns", name, "type", "veth", "peer", "name", f"v{i}", "netns", hub)
            self.run(hub, "ip", "link", "set", f"v{i}", "master", "br0")
            self.run(hub, "ip", "link", "set", f"v{i}", "up")
            self.run(name, "ip", "addr", "add", f"{self.address(i)}/24", "dev", "eth0")
            self.run(name, "ip", "link", "set", "eth0", "up")

    @staticmethod
    def address(i: int) -> str:
        return f"{SUBNET}.1" if i == 0 else f"{SUBNET}.{10 + i}"

    def run(self, name: str, *cmd: str) -> subprocess.CompletedProcess:
        r = subprocess.run(["ip", "netns", "exec", name, *cmd], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"in {name}: {' '.join(cmd)} failed: {r.stderr.strip()}")
        return r

    def popen(self, i: int, cmd: list[str], log: Path, cwd: str | None = None, env: dict | None = None) -> subprocess.Popen:
        """`ip netns exec` execs the command, so the Popen's pid is the command's own."""
        with open(log, "ab") as f:
            return subprocess.Popen(["ip", "netns", "exec", self.names[i], *cmd], stdout=f, stderr=subprocess.STDOUT,
                                    cwd=cwd, env=env)

    def run_capture(self, i: int, cmd: list[str], log: Path, env: dict | None = None, timeout: float = 30.0,
                    cwd: str | None = None) -> subprocess.CompletedProcess:
        """Run a command on host i to its end: stdout captured, stderr appended to `log`."""
        from tests.service.cmdline import REPO

        with open(log, "ab") as f:
            return subprocess.run(["ip", "netns", "exec", self.names[i], *cmd], stdout=subprocess.PIPE, stderr=f, text=True,
                                  cwd=cwd or REPO, env=env, timeout=timeout)

    def cut(self, i: int) -> None:
        """Host i's cable pulled: its veth end goes down; nothing is sent to say so."""
        self.run(self.names[i], "ip", "link", "set", "eth0", "down")

    def close(self) -> None:
        for name in reversed(self._made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        self._made = []
