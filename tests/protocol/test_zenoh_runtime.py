"""Zenoh's thread pools: a process's first session (``protocol.connect.open_session``) runs Zenoh
on one worker thread unless the user set ``$ZENOH_RUNTIME``, and leaves the variable as it was.
Each case is a fresh process, since Zenoh reads the setting once per process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from protocol.config import write_config
from services.launcher import free_port

REPO = Path(__file__).resolve().parents[2]

CHILD = """
import os, sys
from protocol.config import zenoh_config
from protocol.connect import RUNTIME_ENV, open_session
session = open_session(zenoh_config(role="client", path=sys.argv[1]))
names = sorted(open(f"/proc/self/task/{t}/comm").read().strip()
               for t in os.listdir("/proc/self/task"))
print(os.environ.get(RUNTIME_ENV, "<unset>"), ",".join(names))
session.close()
"""
POOLS = ("acc-", "net-", "rx-", "tx-")  # Zenoh's own pools, beside app


def _threads(tmp_path: Path, runtime: str | None) -> tuple[str, list[str]]:
    conf = write_config(tmp_path / "zenoh.json5", free_port())
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if runtime is not None:
        env["ZENOH_RUNTIME"] = runtime
    out = subprocess.run([sys.executable, "-c", CHILD, str(conf)], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    variable, names = out.stdout.split()
    return variable, names.split(",")


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="Linux /proc")
def test_first_session_runs_zenoh_on_one_worker_and_unsets_the_variable(tmp_path):
    variable, names = _threads(tmp_path, None)
    assert variable == "<unset>"  # set only while the session opened: children do not inherit
    assert "app-0" in names
    assert not [n for n in names if n.startswith(POOLS)], names


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="Linux /proc")
def test_a_users_runtime_wins(tmp_path):
    variable, names = _threads(tmp_path, "()")  # '()': Zenoh's default pools
    assert variable == "()"
    assert any(n.startswith(("acc-", "net-")) for n in names), names
