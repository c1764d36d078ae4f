"""A private stack for benchmarks: a skill server (and more) on a port of its own."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from protocol.config import write_config  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def private_stack(*extra: list[str], skill_server: bool = True):
    """Start a skill server and the ``extra`` commands on a private Zenoh port; this process's
    environment points clients at it. Everything started is stopped on exit."""
    tmp = Path(tempfile.mkdtemp(prefix="rsds-bench-"))
    conf = write_config(tmp / "zenoh.json5", free_port())
    env = dict(os.environ, RSDS_ZENOH_CONFIG=str(conf), RSDS_PREFIX="bench", PYTHONPATH=str(REPO),
               RSDS_MODELS=str(tmp / "models"), RSDS_LOG_LEVEL="WARNING")
    os.environ.update(RSDS_ZENOH_CONFIG=str(conf), RSDS_PREFIX="bench")
    commands = ([[sys.executable, "-m", "apps.cli", "serve", "skill-server"]] if skill_server else []) + list(extra)
    procs = [subprocess.Popen(cmd, env=env) for cmd in commands]
    try:
        yield env
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def realtime(priority: int) -> bool:
    """Run this process and every service started after this call under SCHED_FIFO at
    ``priority`` (0: normal scheduling); True if the kernel accepted it here."""
    from realtime import set_realtime_priority

    os.environ["RSDS_REALTIME_PRIORITY"] = str(priority)
    return set_realtime_priority(priority) if priority else False
