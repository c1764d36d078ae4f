"""Shared fixtures: a private Zenoh port per test, and real service processes that each test
stops."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.launcher import private_env

REPO = Path(__file__).resolve().parent.parent
PREFIX = "rsdstest"


def wait_until(predicate, timeout: float, interval: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"{what} not met within {timeout} s")


class Processes:
    """Starts service processes (spawned, never forked after a session opens) and stops them all."""

    def __init__(self, env: dict, log_dir: Path):
        self.env = env
        self.log_dir = log_dir
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str, name: str = "service", cwd: Path | None = None) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}-{len(self.procs)}.log", "wb")
        proc = subprocess.Popen([sys.executable, "-m", "apps.cli", *args], env=self.env,
                                stdout=log, stderr=subprocess.STDOUT, cwd=cwd or REPO,
                                start_new_session=True)
        proc.log_path = Path(log.name)
        self.procs.append(proc)
        return proc

    def stop(self, proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 10.0) -> int:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        return proc.returncode

    def stop_all(self):
        for proc in self.procs:
            self.stop(proc)


@pytest.fixture
def zenoh_env(tmp_path, monkeypatch):
    """A Zenoh config on a port of this test's own, in os.environ (for clients) and returned."""
    env = private_env(tmp_path, prefix=PREFIX, log_level="DEBUG")
    for key in ("RSDS_ZENOH_CONFIG", "RSDS_PREFIX"):
        monkeypatch.setenv(key, env[key])
    return env


@pytest.fixture
def processes(zenoh_env, tmp_path):
    procs = Processes(zenoh_env, tmp_path)
    yield procs
    procs.stop_all()


@pytest.fixture(scope="module")
def module_stack(tmp_path_factory):
    """(env, Processes) shared by one test module, for tests that only read from a service."""
    folder = tmp_path_factory.mktemp("stack")
    env = private_env(folder, prefix=PREFIX, log_level="DEBUG")
    procs = Processes(env, folder)
    yield env, procs
    procs.stop_all()
