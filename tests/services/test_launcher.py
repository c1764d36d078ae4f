"""`rsds up` / `status` / `down`: the compose services under the real supervisor."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from clients import SkillClient
from services.launcher import DEFAULT_COMPOSE, LauncherError, Stack, load_compose

STARTUP_TIMEOUT = 90.0  # s
STATE = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0); it counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def rsds(env, root, *args, timeout=120):
    return subprocess.run([sys.executable, "-m", "apps.cli", "--root", str(root), *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_compose_file_is_compose_specification():
    doc = yaml.safe_load(DEFAULT_COMPOSE.read_text())
    extensions = {k for k in doc if k.startswith("x-")}
    top_level = {"name", "services", "networks", "volumes", "configs", "secrets"}
    assert set(doc) <= top_level | extensions
    for name, service in doc["services"].items():
        for required in ("command", "environment", "healthcheck", "restart"):
            assert required in service, f"{name} lacks {required}"
        assert service["healthcheck"]["test"][0] in ("CMD", "CMD-SHELL")
        assert service["command"][0] == "rsds"
    assert "skill-server" in load_compose()


def test_variables_without_a_value_pass_through(tmp_path):
    doc = tmp_path / "compose.yaml"
    doc.write_text("services:\n"
                   "  a:\n    command: [rsds, serve, sim]\n"
                   "    environment:\n      KEEP: '1'\n      FROM_CALLER:\n"
                   "  b:\n    command: [rsds, serve, sim]\n"
                   "    environment: [KEEP=2, FROM_CALLER]\n")
    specs = load_compose(doc)
    assert specs["a"].environment == {"KEEP": "1"} and specs["b"].environment == {"KEEP": "2"}
    real = load_compose()
    # off unless the caller sets it
    assert "RSDS_REALTIME_PRIORITY" not in real["skill-server"].environment


def test_bad_compose_is_refused(tmp_path):
    bad = tmp_path / "compose.yaml"
    bad.write_text("services:\n  x:\n    command: 42\n")
    with pytest.raises(LauncherError, match="command"):
        load_compose(bad)
    with pytest.raises(LauncherError, match="unknown service"):
        Stack(tmp_path).write_config(["nope"])


def test_up_detached_serves_restarts_on_crash_and_down_leaves_nothing(zenoh_env, tmp_path):
    root = tmp_path / "stack"
    root.mkdir()
    up = rsds(zenoh_env, root, "up", "--detach", "skill-server")
    assert up.returncode == 0, up.stdout + up.stderr
    stack = Stack(root)
    try:
        assert (root / "var" / "run" / "supervisord.conf").exists()
        with SkillClient(timeout=5.0) as client:
            client.wait_for(timeout=STARTUP_TIMEOUT)
            v1 = client.velocity("geodesic", STATE)
            status = rsds(zenoh_env, root, "status")
            assert status.returncode == 0 and "skill-server" in status.stdout
            assert "RUNNING" in status.stdout
            (info,) = stack.processes()
            child = info["pid"]
            os.kill(child, signal.SIGKILL)  # a crash: supervisor must restart it
            deadline = time.monotonic() + STARTUP_TIMEOUT
            while True:
                procs = stack.processes()
                if procs[0]["pid"] not in (0, child) and procs[0]["statename"] == "RUNNING":
                    break
                assert time.monotonic() < deadline, procs
                time.sleep(0.2)
            new_child = procs[0]["pid"]
            deadline = time.monotonic() + STARTUP_TIMEOUT
            while True:
                try:
                    v2 = client.velocity("geodesic", STATE)
                    break
                except Exception:
                    assert time.monotonic() < deadline
                    time.sleep(0.2)
            np.testing.assert_allclose(v1, v2)
        logs = rsds(zenoh_env, root, "logs", "skill-server")
        hosting = [line for line in logs.stdout.splitlines() if "hosting " in line]
        assert logs.returncode == 0 and any("geodesic" in line for line in hosting), logs.stdout
        supervisord = stack.supervisord_pid()
    finally:
        down = rsds(zenoh_env, root, "down")
    assert down.returncode == 0 and "stopped" in down.stdout
    for pid in (supervisord, child, new_child):
        assert not alive(pid), (f"process {pid} survived rsds down: "
                                f"{open(f'/proc/{pid}/cmdline').read()!r} "
                                f"{open(f'/proc/{pid}/stat').read()!r} "
                                f"of {(supervisord, child, new_child)}")
    assert rsds(zenoh_env, root, "status").returncode == 3


def test_up_in_foreground_stops_everything_on_ctrl_c(zenoh_env, tmp_path):
    root = tmp_path / "fg"
    root.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "--root", str(root), "up",
                             "skill-server"],
                            env=zenoh_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stack = Stack(root)
    try:
        with SkillClient(timeout=5.0) as client:
            client.wait_for(timeout=STARTUP_TIMEOUT)
            assert client.velocity("geodesic", STATE).shape == (7,)
        child = stack.processes()[0]["pid"]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) is not None
    finally:
        if proc.poll() is None:
            proc.kill()
            stack.down()
    assert not alive(child)
    assert stack.supervisord_pid() is None
