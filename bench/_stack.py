"""A private stack for benchmarks: a skill server (and more) on a port of its own."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:  # run as ``python bench/<file>.py``: the repository is not on it
    sys.path.insert(0, str(REPO))

from protocol.config import ENV_CONFIG, ENV_PREFIX  # noqa: E402 (needs the path set above)
from services.launcher import private_env  # noqa: E402 (needs the path set above)


@contextmanager
def private_stack(*extra: list[str], skill_server: bool = True):
    """Start a skill server and the ``extra`` commands on a private Zenoh port; this process's
    environment points clients at it. Everything started is stopped on exit."""
    env = private_env(Path(tempfile.mkdtemp(prefix="rsds-bench-")), prefix="bench",
                      log_level="WARNING")
    os.environ.update({key: env[key] for key in (ENV_CONFIG, ENV_PREFIX)})
    server = [sys.executable, "-m", "apps.cli", "serve", "skill-server"]
    commands = ([server] if skill_server else []) + list(extra)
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
