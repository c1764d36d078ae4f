"""Faults that close Zenoh sessions, with real processes (docs/reliability.md "Faults that close
sessions"):

- `kill -9` of a one-host cell's router while an execution runs, under the process manager
  (`rsds up --detach router skill-server sim trainer`: supervisord and compose.yaml's restart
  policy). Every process of the host loses its one link at once; supervisord restarts the
  router and the processes reconnect by themselves (deploy/service.json5's connect retry).
  And a router that stays away: the client ends the execution with that reason.
- The skill host's link cut for longer than Zenoh's 10 s lease, in the three-host cell of
  tests/network/test_hosts.py: the routers' sessions expire, and open again when the link is
  back.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from clients import Pose
from services.launcher import Stack
from tests.conftest import REPO, wait_until
from tests.network import netns, test_hosts
from tests.network.cell import OneHostCell, rsds
from tests.network.drive import limits_check
from tests.services.test_faults import (
    AT_REST,
    STARTUP_TIMEOUT,
    answers,
    check_store,
    pid_of,
    served_version,
    serves_again,
    start_job,
    wait_restarted,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

GOAL = Pose((0.5, -0.2, 0.3), Pose.HAND_DOWN)
SERVICES = ("skill-server", "sim", "trainer")
# s from the kill until the client has the execution's end. The router is back within a
# second or two (supervisord at once; it imports no torch), every session reconnects within
# its retry period (at most 1 s) after that, and the simulator ends a silent execution after
# 1 s (abort_after_s). The bound leaves room for a loaded 2-core machine.
END_BOUND = 10.0
# s from the kill until a velocity query from the client is answered again.
SERVE_BOUND = 15.0
LEASE_S = 10.0  # Zenoh's default transport lease: a link silent this long closes its session
LONG_CUT_S = 12.5  # s the skill host is off the network: past the lease, with room to see it
# s from the link's return until the control host's client has the skill server alive and
# answering again: the routers' connect retry (at most 1 s apart, deploy/multi-host) and a
# TLS handshake, then the declarations; the client process itself was started during the cut.
RELINK_BOUND = 10.0
# s from the cut until the control host's client has the execution's end: the simulator and the
# client are on the same side of the cut, and the simulator aborts after 1 s of silence.
CUT_END_BOUND = 5.0

cell = test_hosts.cell  # the three-host cell (a module fixture: this module gets its own)


@pytest.fixture(scope="module")
def cell_up(tmp_path_factory):
    """A one-host cell under supervisord: the router and every service; a client of it."""
    tmp = tmp_path_factory.mktemp("router-kill")
    one = OneHostCell(tmp)
    root = tmp / "host"
    root.mkdir()
    env = dict(one.env(), RSDS_ROUTER_LISTEN=f"tcp/127.0.0.1:{one.port}")
    stack = Stack(root)
    client = None
    try:
        up = rsds(env, "--root", str(root), "up", "--detach", "router", *SERVICES,
                  timeout=STARTUP_TIMEOUT)
        assert up.returncode == 0, up.stdout + up.stderr
        client = one.client()
        client.wait_for("skill_server", "sim", "trainer", timeout=STARTUP_TIMEOUT)
        wait_until(lambda: answers(client), 30.0, interval=0.2, what="velocity answered")
        yield stack, client
    finally:
        if client is not None:
            client.close()
        rsds(env, "--root", str(root), "down")
        one.close()


def test_kill_9_of_the_router_mid_execution(cell_up):
    stack, client = cell_up
    others = {name: pid_of(stack, name) for name in SERVICES}
    job = start_job(client, "routerkill")
    client.reset()
    run = client.execute("geodesic", GOAL, timeout=20)
    time.sleep(0.5)
    old = pid_of(stack, "router")
    os.kill(old, signal.SIGKILL)
    killed = time.monotonic()
    # Asked while the router is away, the job must not take our lost link for its trainer's
    # end (it did: failed, "the trainer ... is gone").
    wait_until(lambda: not _linked(client), 2.0, what="the client unlinked")
    assert job.progress(refresh=True).status == "running", job.progress()
    result = run.result(timeout=60, records=True)
    seen = time.monotonic() - killed
    print(f"router killed: execution {result.status} ({result.reason}) seen after {seen:.2f} s")
    assert result.status in ("succeeded", "aborted"), result
    if result.status == "aborted":
        assert "velocity source silent" in result.reason, result
    assert seen < END_BOUND, seen
    assert result.records, "the simulator's records reached the client"
    check = limits_check(result.records)
    assert check["over_limits"] == [], check
    wait_restarted(stack, "router", old)
    wait_until(lambda: answers(client), SERVE_BOUND, interval=0.1, what="velocity answered")
    served = time.monotonic() - killed
    print(f"velocity answered again {served:.2f} s after the kill")
    version = job.result(timeout=180)  # the trainer ran on, behind the restarted router
    print(f"the training job finished: version {version}")
    wait_until(lambda: _at_rest(client), 5.0, what="at rest")
    serves_again(client)  # every service alive; an execution from home succeeds, in limits
    wait_until(lambda: served_version(client, "routerkill") == version, 30.0,
               what="new model served")
    assert check_store(stack.root)["routerkill"] == [version]
    assert {name: pid_of(stack, name) for name in SERVICES} == others, "a service restarted"


def _at_rest(client) -> bool:
    return float(np.linalg.norm(client.state()["twist"])) < AT_REST


def _linked(client) -> bool:
    return bool(list(client.session.info.routers_zid()))


def _supervisorctl(stack: Stack, *args: str) -> None:
    done = subprocess.run([sys.executable, "-m", "supervisor.supervisorctl", "-c",
                           str(stack.conf_path), *args], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr


def test_a_router_that_stays_away_ends_the_execution_with_that_reason(cell_up, monkeypatch):
    """The router stopped (by the process manager, so that it stays stopped) during an
    execution: the client waits ROUTER_GONE_AFTER for its link (here 2 s instead of 15), then
    ends the execution ABORTED with that reason rather than waiting on. Started again, the
    router serves the same processes."""
    stack, client = cell_up
    monkeypatch.setattr("clients.robot.ROUTER_GONE_AFTER", 2.0)
    others = {name: pid_of(stack, name) for name in SERVICES}
    client.reset()
    run = client.execute("geodesic", GOAL, timeout=20)
    time.sleep(0.5)
    _supervisorctl(stack, "stop", "router")
    stopped = time.monotonic()
    result = run.result(timeout=30)
    seen = time.monotonic() - stopped
    print(f"router stopped: execution {result.status} ({result.reason}) after {seen:.2f} s")
    assert result.status == "aborted" and "no link to the Zenoh router" in result.reason, result
    assert 2.0 <= seen < 2.0 + END_BOUND, seen
    _supervisorctl(stack, "start", "router")
    serves_again(client)
    assert {name: pid_of(stack, name) for name in SERVICES} == others, "a service restarted"


def _spawn(hosts, env, *args: str) -> subprocess.Popen:
    """tests/network/drive.py on the control host, not waited for."""
    return subprocess.Popen(["ip", "netns", "exec", hosts.ns("control"), sys.executable,
                             "tests/network/drive.py", *args], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, text=True)


def _answer(proc: subprocess.Popen, timeout: float) -> dict:
    return json.loads(proc.communicate(timeout=timeout)[0].strip().splitlines()[-1])


@pytest.mark.skipif(netns.available() is not None, reason=str(netns.available()))
def test_link_cut_past_the_lease_expires_the_sessions_and_they_reopen(cell):
    """The skill host's link down for LONG_CUT_S (> the 10 s lease) from 0.3 s into an
    execution: the execution ends ABORTED for the velocity source's silence while the link is
    down; the routers' sessions across the cut expire (the control host stops seeing the skill
    server's token); when the link is back they open again by themselves, and the same
    processes serve an execution across the hosts."""
    hosts, env, services = cell
    run = _spawn(hosts, env, "execute", "0.5", "-0.2", "0.3")
    procs = [run]
    try:
        assert run.stdout.readline().strip() == "started"
        time.sleep(0.3)  # moving now
        hosts.link("skills", up=False)
        cut = time.monotonic()
        procs.append(gone := _spawn(hosts, env, "gone", "skill_server"))
        out = _answer(run, LONG_CUT_S - 1.0)
        ended = time.monotonic() - cut
        expired = _answer(gone, cut + LONG_CUT_S - 0.2 - time.monotonic())
        expired_s = time.monotonic() - cut
        procs.append(back := _spawn(hosts, env, "replicas", "1"))
        time.sleep(max(0.0, cut + LONG_CUT_S - time.monotonic()))
        hosts.link("skills", up=True)
        up = time.monotonic()
        relinked = _answer(back, RELINK_BOUND + 30)
        relinked_s = time.monotonic() - up
    finally:
        hosts.link("skills", up=True)
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
    print(f"long cut: execution {out['status']} ({out['reason']}) seen {ended:.2f} s into the "
          f"cut; skill server's token gone at control {expired_s:.2f} s into it; alive and "
          f"answering {relinked_s:.2f} s after the link's return")
    assert out["status"] == "aborted" and "silent" in out["reason"], out
    assert ended < CUT_END_BOUND, ended
    assert out["over_limits"] == [] and out["final_speed"] < 1e-3, out
    assert expired["gone"] and LEASE_S - 1.0 < expired_s < LONG_CUT_S, (expired, expired_s)
    assert relinked == {"alive": 1, "answers": 1}, relinked
    assert relinked_s < RELINK_BOUND, relinked_s
    assert all(p.poll() is None for p in services.values()), "a service died or restarted"
    again = test_hosts.drive(hosts, env, "execute", *map(str, test_hosts.GOAL))
    assert again["status"] == "succeeded" and again["over_limits"] == [], again
