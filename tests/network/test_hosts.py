"""A cell of three hosts (network namespaces, tests/network/netns.py), one router each (Zenoh's
router mode, deploy/multi-host/router.json5, TLS between routers), every process in client
mode behind its host's router with its own identity:

    control: router, simulator, the client (tests/network/drive.py)
    skills:  router, skill server
    trainer: router, trainer (and, for the last test, a replica skill server)
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.network import netns
from tests.network.cell import MULTI_HOST_ROUTER, base_env, host_env, make_cell, router_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300),
              pytest.mark.skipif(netns.available() is not None,
                                 reason=str(netns.available()))]

ROUTER_TLS_PORT = 7448
LOCAL_PORT = 7447  # each namespace has its own loopback, so every host uses the default port
CUT_S = 2.0  # s the skill server's host is off the network
GOAL = (0.5, 0.2, 0.3)  # m, reachable, about 0.2 m from the start pose
# s without a fresh answer while moving, over the whole execution (test_failover.py bounds a
# window around the kill by 0.3 s): on this shared 2-core machine busy moments alone make runs
# of 0.15-0.3 s (measured 0.29 s at a load of 15); the execution aborts only after 1 s.
MAX_STALE_RUN = 0.5


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hosts")
    hosts = netns.Hosts(tmp)
    try:
        hosts.make()
        secrets = make_cell(tmp / "cell", *(f"{h}={hosts.address(h)}" for h in netns.HOSTS))
        base = base_env(tmp)
        peers = {"control": [], "skills": ["control"], "trainer": ["control", "skills"]}
        for host, connect in peers.items():
            env = router_env(base, secrets / host,
                             [f"tcp/127.0.0.1:{LOCAL_PORT}",
                              f"tls/{hosts.address(host)}:{ROUTER_TLS_PORT}"],
                             [f"tls/{hosts.address(p)}:{ROUTER_TLS_PORT}" for p in connect],
                             config=MULTI_HOST_ROUTER)
            hosts.start(host, ["-m", "apps.cli", "serve", "router"], env, f"router-{host}")
        envs = {h: host_env(dict(base, RSDS_MODELS=str(tmp / f"models-{h}"),
                                 RSDS_JOBS=str(tmp / "jobs")), secrets / h, LOCAL_PORT)
                for h in netns.HOSTS}
        time.sleep(1.0)  # the routers listen before their clients' 5 s connect timeout starts
        services = {"sim": hosts.start("control", ["-m", "apps.cli", "serve", "sim"],
                                       envs["control"], "sim"),
                    "skill_server": hosts.start("skills", ["-m", "apps.cli", "serve",
                                                           "skill-server"],
                                                envs["skills"], "skill-server"),
                    "trainer": hosts.start("trainer", ["-m", "apps.cli", "serve", "trainer"],
                                           envs["trainer"], "trainer")}
        drive(hosts, envs["control"], "wait", "sim", "skill_server", "trainer", timeout=150)
        # Alive is not yet serving: the first answers across the routers can take over a
        # second after the token (seen: an execution right after it aborted, never answered).
        assert drive(hosts, envs["control"], "replicas", "1", timeout=150) == \
            {"alive": 1, "answers": 1}
        hosts.envs = envs  # the replica test starts a second skill server on the trainer host
        yield hosts, envs["control"], services
    finally:
        hosts.close()


def drive(hosts, env, *args: str, timeout: float = 90) -> dict:
    """Run the client on the control host and return its JSON answer."""
    done = subprocess.run(["ip", "netns", "exec", hosts.ns("control"), sys.executable,
                           "tests/network/drive.py", *args], env=env, cwd=netns.REPO,
                          capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout + done.stderr + _logs(hosts)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _logs(hosts) -> str:
    return "".join(f"\n--- {p.log_path.name}\n" + p.log_path.read_text()[-1500:]
                   for p in hosts.procs)


def test_execution_succeeds_across_hosts(cell):
    hosts, env, _ = cell
    out = drive(hosts, env, "execute", *map(str, GOAL))
    assert out["status"] == "succeeded", out
    assert out["over_limits"] == [], out


def test_training_on_the_trainer_host_hot_swaps_the_model_on_the_skill_host(cell):
    hosts, env, _ = cell
    out = drive(hosts, env, "train", "netns_angle", timeout=270)
    assert out["version"] >= 1 and out["served_version"] == out["version"], out


def _execute_through_a_cut(hosts, env) -> dict:
    """An execution from the control host, the skill host's link cut for CUT_S once it moves;
    drive.py's result (the link is up again whatever happens)."""
    run = subprocess.Popen(["ip", "netns", "exec", hosts.ns("control"), sys.executable,
                            "tests/network/drive.py", "execute", "0.5", "-0.2", "0.3"],
                           env=env, cwd=netns.REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert run.stdout.readline().strip() == "started"
        time.sleep(0.3)  # moving now
        hosts.link("skills", up=False)
        time.sleep(CUT_S)
        hosts.link("skills", up=True)
        return json.loads(run.communicate(timeout=60)[0].strip().splitlines()[-1])
    finally:
        hosts.link("skills", up=True)
        if run.poll() is None:
            run.kill()


def test_cut_link_holds_the_robot_and_everything_serves_again_without_a_restart(cell):
    """2 s without the skill server's host: the simulator's velocity source falls silent; the
    robot brakes to rest within its limits, and after the 1 s grace period the execution ends
    ABORTED with the reason (docs/reliability.md). When the link is back, the same processes
    serve a new execution."""
    hosts, env, services = cell
    out = _execute_through_a_cut(hosts, env)
    assert out["over_limits"] == [], out
    if out["status"] != "succeeded":
        assert out["status"] == "aborted" and "silent" in out["reason"], out
        assert out["final_speed"] < 1e-3, out  # braked to rest
    assert all(p.poll() is None for p in services.values()), "a service died or restarted"
    again = drive(hosts, env, "execute", *map(str, GOAL))
    assert again["status"] == "succeeded", again


def test_cut_link_to_the_replica_in_use_aborts_nothing(cell):
    """A second skill server (a replica) on the trainer host; the skill host's link cut for
    2 s during an execution. Every query reaches both replicas and the simulator takes the
    first answer (docs/reliability.md "Replicas"), so the execution goes on through the
    replica with no abort and no longer without a fresh answer than in a quiet moment; when
    the link is back both replicas serve, with the same processes."""
    hosts, env, services = cell
    replica = hosts.start("trainer", ["-m", "apps.cli", "serve", "skill-server"],
                          hosts.envs["trainer"], "skill-server-replica")
    assert drive(hosts, env, "replicas", "2", timeout=150) == {"alive": 2, "answers": 2}
    out = _execute_through_a_cut(hosts, env)
    print(f"replica link cut: {out['status']}, longest without a fresh answer "
          f"{out['longest_stale_s']:.3f} s, {out['duration']:.2f} s of execution")
    assert out["status"] == "succeeded", out
    assert out["over_limits"] == [], out
    assert out["longest_stale_s"] <= MAX_STALE_RUN, out
    assert out["duration"] > 0.3, out  # the cut came during the execution
    assert all(p.poll() is None for p in (*services.values(), replica))
    assert drive(hosts, env, "replicas", "2") == {"alive": 2, "answers": 2}
    again = drive(hosts, env, "execute", *map(str, GOAL))
    assert again["status"] == "succeeded", again
