"""Hosts for tests: three Linux network namespaces on one private subnet, made and removed by
the test (root and iproute2; CI runs as root).

    control 10.250.0.1 (br0) ──veth── skills 10.250.0.2 (eth0)
                       └──────veth── trainer 10.250.0.3 (eth0)

The control host holds a bridge that the other two hosts' veth links plug into, so each host
has one address and cutting a host's link is ``ip link set eth0 down`` in its namespace.
Every name starts with ``rsdst<pid>-``: a namespace left by a crashed run is found by its
dead pid and removed before a new one is made. Both ends of every veth live in the test's
namespaces (made there directly), so nothing of the host's own network is touched, and
traffic goes only to loopback or to these addresses.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import REPO

SUBNET = "10.250.0"
HOSTS = {"control": 1, "skills": 2, "trainer": 3}
_NAME = re.compile(r"^rsdst(\d+)-")


def available() -> str | None:
    """None when namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "network namespaces need iproute2 (apt-get install iproute2)"
    return None


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10,
                          check=check)


def _namespaces() -> list[str]:
    out = ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def remove_stale() -> None:
    """Delete the namespaces of test runs whose process is gone."""
    for name in _namespaces():
        m = _NAME.match(name)
        if m and not Path(f"/proc/{m.group(1)}").exists():
            ip("netns", "del", name, check=False)


class Hosts:
    """The three namespaces; ``address(host)``, ``start(host, argv, env)``, ``cut(host)``."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.tag = f"rsdst{os.getpid()}-{int(time.monotonic() * 1000) % 100000}"
        self.procs: list[subprocess.Popen] = []
        self.made: list[str] = []

    def ns(self, host: str) -> str:
        return f"{self.tag}-{host[:3]}"

    def address(self, host: str) -> str:
        return f"{SUBNET}.{HOSTS[host]}"

    def make(self) -> "Hosts":
        remove_stale()
        for host in HOSTS:
            ip("netns", "add", self.ns(host))
            self.made.append(self.ns(host))
            ip("-n", self.ns(host), "link", "set", "lo", "up")
        ctl = self.ns("control")
        ip("-n", ctl, "link", "add", "br0", "type", "bridge")
        ip("-n", ctl, "addr", "add", f"{self.address('control')}/24", "dev", "br0")
        ip("-n", ctl, "link", "set", "br0", "up")
        for host in ("skills", "trainer"):
            port = f"v{host[:3]}"
            ip("link", "add", "eth0", "netns", self.ns(host), "type", "veth",
               "peer", "name", port, "netns", ctl)
            ip("-n", ctl, "link", "set", port, "master", "br0", "up")
            ip("-n", self.ns(host), "addr", "add", f"{self.address(host)}/24", "dev", "eth0")
            ip("-n", self.ns(host), "link", "set", "eth0", "up")
        return self

    def start(self, host: str, argv: list[str], env: dict, name: str) -> subprocess.Popen:
        """Run ``python argv...`` in ``host``'s namespace, its output in ``name``.log."""
        log = open(self.log_dir / f"{name}.log", "wb")
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns(host), sys.executable, *argv],
                                env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        proc.log_path = Path(log.name)
        self.procs.append(proc)
        return proc

    def link(self, host: str, up: bool) -> None:
        ip("-n", self.ns(host), "link", "set", "eth0", "up" if up else "down")

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        for name in self.made:
            ip("netns", "del", name, check=False)
