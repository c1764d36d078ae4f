"""Real-time scheduling: the priority's checks, its effect on a fresh process and the threads
it starts, and the skill server under SCHED_FIFO (a real process)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from clients import SkillClient
from realtime import CPU_LATENCY_DEVICE, check_priority, hold_cpu_latency, priority_from_env

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("bad", [-1, 99, 1.5, True, "5", None])
def test_priority_outside_0_to_98_is_refused(bad):
    with pytest.raises(ValueError, match="from 0 \\(off\\) to 98"):
        check_priority(bad)
    assert [check_priority(p) for p in (0, 1, 98)] == [0, 1, 98]


def test_priority_from_env_names_the_variable(monkeypatch):
    monkeypatch.setenv("RSDS_REALTIME_PRIORITY", "fast")
    with pytest.raises(ValueError, match="RSDS_REALTIME_PRIORITY='fast'"):
        priority_from_env()
    monkeypatch.setenv("RSDS_REALTIME_PRIORITY", "7")
    assert priority_from_env() == 7
    monkeypatch.delenv("RSDS_REALTIME_PRIORITY")
    assert priority_from_env() == 0


CHILD = """
import os, threading
from realtime import normal_priority, set_realtime_priority
before = os.sched_getscheduler(0)
ok = set_realtime_priority(5)
seen = {}
def worker():
    seen['inherited'] = os.sched_getscheduler(0)
    normal_priority()
    seen['after_normal'] = os.sched_getscheduler(0)
t = threading.Thread(target=worker); t.start(); t.join()
print(ok, before, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority,
      seen['inherited'], seen['after_normal'])
"""


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")
def test_fifo_is_set_inherited_by_new_threads_and_undone_by_normal_priority():
    out = subprocess.run([sys.executable, "-c", CHILD], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    ok, before, now, prio, inherited, after = out.stdout.split()
    if ok == "True":
        assert (int(now), int(prio), int(inherited)) == (os.SCHED_FIFO, 5, os.SCHED_FIFO)
        assert int(after) == os.SCHED_OTHER  # the worker went back; the main thread kept FIFO
    else:  # not permitted here: nothing changed, and it said why
        assert int(now) == int(before) == int(inherited)
        assert "CAP_SYS_NICE" in out.stderr


HOLD = """
import os, struct
from realtime import (CPU_LATENCY_DEVICE, hold_cpu_latency, release_cpu_latency,
                      set_realtime_priority)
def now():
    fd = os.open(CPU_LATENCY_DEVICE, os.O_RDONLY)
    try:
        return struct.unpack("i", os.read(fd, 4))[0]
    finally:
        os.close(fd)
before = now()
held = hold_cpu_latency(0)
during = now()
release_cpu_latency()
after = now()
fifo = set_realtime_priority(5)  # real-time mode holds it too
print(held, before, during, after, fifo, now())
"""


@pytest.mark.skipif(not os.access(CPU_LATENCY_DEVICE, os.R_OK | os.W_OK),
                    reason="PM QoS device absent or not writable (needs root)")
def test_cpu_latency_is_held_released_and_part_of_realtime_mode():
    out = subprocess.run([sys.executable, "-c", HOLD], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    held, before, during, after, fifo, in_fifo = out.stdout.split()
    assert held == "True" and int(during) == 0  # the machine-wide target is ours while held
    assert int(after) == int(before)  # released: back to what the others ask
    if fifo == "True":
        assert int(in_fifo) == 0
    with pytest.raises(ValueError, match="non-negative integer"):
        hold_cpu_latency(-1)


def test_bad_priority_on_the_command_line_is_refused(zenoh_env):
    cmd = [sys.executable, "-m", "apps.cli", "serve", "skill-server", "--realtime-priority", "120"]
    out = subprocess.run(cmd, cwd=REPO, env=zenoh_env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "--realtime-priority" in out.stderr and "0 (off) to 98" in out.stderr


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")
def test_skill_server_serves_under_fifo(processes, zenoh_env):
    processes.env = dict(processes.env, RSDS_REALTIME_PRIORITY="3")
    proc = processes.start("serve", "skill-server", name="skill-server-rt")
    with SkillClient(timeout=5.0) as client:
        client.wait_for(timeout=60)
        goal = np.array([0.5, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0])
        v = client.velocity("geodesic", goal + [0.1, 0, 0, 0, 0, 0, 0])
        assert v[0] < 0  # toward the goal
        policies = {}
        for task in Path(f"/proc/{proc.pid}/task").iterdir():
            try:
                policies[int(task.name)] = os.sched_getscheduler(int(task.name))
            except OSError:  # a thread that ended meanwhile
                pass
    log = proc.log_path.read_text(errors="replace")
    permitted = "SCHED_FIFO priority 3" in log or _wait_log(proc)
    if permitted:
        assert policies[proc.pid] == os.SCHED_FIFO
        # Zenoh's threads inherited it; the model loader went back to normal scheduling
        assert sum(p == os.SCHED_FIFO for p in policies.values()) >= 3
        assert os.SCHED_OTHER in policies.values()
    else:
        assert set(policies.values()) == {os.SCHED_OTHER}


def _wait_log(proc, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = proc.log_path.read_text(errors="replace")
        if "SCHED_FIFO priority 3" in text:
            return True
        if "not set" in text:
            return False
        time.sleep(0.1)
    return False
