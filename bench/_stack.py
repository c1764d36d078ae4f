"""Private stacks for benchmarks on ports of their own: a skill server (and more) started
directly, or every service of compose.yaml under `rsds up`; the CPU time of a process."""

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
from services.launcher import Stack, private_env  # noqa: E402 (needs the path set above)

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


@contextmanager
def private_stack(*extra: list[str], skill_server: bool = True, pids: list | None = None):
    """Start a skill server and the ``extra`` commands on a private Zenoh port; this process's
    environment points clients at it. Everything started is stopped on exit. ``pids``: a list
    that gets the process ids, in the order started (the skill server first)."""
    env = private_env(Path(tempfile.mkdtemp(prefix="rsds-bench-")), prefix="bench",
                      log_level="WARNING")
    os.environ.update({key: env[key] for key in (ENV_CONFIG, ENV_PREFIX)})
    server = [sys.executable, "-m", "apps.cli", "serve", "skill-server"]
    commands = ([server] if skill_server else []) + list(extra)
    procs = [subprocess.Popen(cmd, env=env) for cmd in commands]
    if pids is not None:
        pids.extend(p.pid for p in procs)
    try:
        yield env
    finally:
        stop(procs)


def stop(procs, timeout: float = 10.0) -> None:
    """SIGTERM every process, then SIGKILL what has not exited ``timeout`` s later (named on
    stderr: a service slow to stop is a finding)."""
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            print(f"pid {p.pid} still running {timeout:g} s after SIGTERM: killed",
                  file=sys.stderr)
            p.kill()
            p.wait(10)


def realtime(priority: int) -> bool:
    """Run this process and every service started after this call under SCHED_FIFO at
    ``priority`` (0: normal scheduling); True if the kernel accepted it here."""
    from realtime import set_realtime_priority

    os.environ["RSDS_REALTIME_PRIORITY"] = str(priority)
    return set_realtime_priority(priority) if priority else False


@contextmanager
def rsds_up(prefix: str = "stack"):
    """``rsds up --detach`` of every service of compose.yaml (skill server, simulator,
    trainer, under supervisor) in a folder and on a Zenoh port of their own; yields (the
    environment a client of that stack needs, {service: pid}). ``rsds down`` on exit."""
    root = Path(tempfile.mkdtemp(prefix="rsds-bench-up-"))
    env = private_env(root, prefix=prefix, log_level="WARNING")
    saved = dict(os.environ)
    stack = Stack(root)
    try:
        os.environ.update(env)  # supervisord and its services inherit it
        try:
            stack.up(detach=True, wait=180)
        finally:
            os.environ.clear()
            os.environ.update(saved)
        pids = {p["name"]: int(p["pid"]) for p in stack.processes()}
        yield env, pids
    finally:
        stack.down()


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far, all its threads (/proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
