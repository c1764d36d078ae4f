"""Two skill servers hosting the same skills (replicas): `kill -9` of one during an execution,
and a hot swap reaching both. Real processes in a one-host cell (a router, every process
connected to it; the deployment replicas are for).

Every velocity query reaches both replicas (Zenoh's default target for queryables that are
not `complete`), and the simulator keeps the first answer, so losing one replica costs no
answer at all; a replica that is gone simply stops answering (docs/reliability.md)."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
import zenoh

from clients import Pose
from tests.conftest import wait_until
from tests.network.cell import OneHostCell, raw_session
from tests.services.trainer_helpers import STARTUP_TIMEOUT, geodesic_bytes

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

GOAL = Pose((0.5, -0.2, 0.3), Pose.HAND_DOWN)
MOVING = 0.01  # m from the goal: farther than this the field's target twist is never zero
STATE = [0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0]
RECORD_PERIOD = 0.01  # s between the result's records
# s of consecutive stale records. Measured on the shared 2-core machine at a load of 12: runs
# of up to 0.15 s, before the kill as after it (a busy moment, not the failover); 0.3 s stale is
# 0.35 s without an answer, far from the 1 s after which an execution aborts.
MAX_STALE_RUN = 0.3


def longest_run(flags: np.ndarray) -> int:
    best = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


@pytest.fixture(scope="module")
def replicas(tmp_path_factory):
    """One stack for the module: the swap test runs first, the kill test last."""
    cell = OneHostCell(tmp_path_factory.mktemp("replicas"))
    client = None
    try:
        cell.start_router()
        servers = [cell.start("serve", "skill-server", name=f"skill-server-{i}") for i in range(2)]
        cell.start("serve", "sim", name="sim")
        client = wait_until(lambda: _client(cell), 30.0, what="the router")
        client.wait_for("sim", timeout=STARTUP_TIMEOUT)
        wait_until(lambda: len(client.services().get("skill_server", [])) == 2,
                   STARTUP_TIMEOUT, what="two skill servers alive")
        yield client, servers, cell
    finally:
        if client is not None:
            client.close()
        cell.close()


def _client(cell):
    try:
        return cell.client()
    except ValueError:  # the router is not listening yet
        return None


def versions(client, skill: str = "geodesic") -> list[int]:
    """The model version of each replica's answer to one query (no consolidation)."""
    from protocol import decode, encode_with_array

    payload = encode_with_array({}, "x", np.array([STATE]))
    replies = client.session.get(client.keys.velocity(skill), payload=payload, timeout=2.0,
                                 consolidation=zenoh.ConsolidationMode.NONE)
    return sorted(decode(r.ok.payload.to_bytes())["model_version"] for r in replies if r.ok)


def test_a_hot_swap_reaches_both_replicas(replicas):
    client, _, cell = replicas
    with raw_session(cell.port, cell_dir=cell.dir, identity="trainer") as trainer:
        trainer.put(client.keys.model("geodesic"), geodesic_bytes("geodesic", 2, speed=0.4))
    wait_until(lambda: versions(client) == [2, 2], 10.0, what="both replicas at version 2")


def test_kill_9_of_a_replica_mid_execution_aborts_nothing(replicas):
    client, servers, cell = replicas
    assert len(versions(client)) == 2  # both answer every query
    start = time.monotonic()
    run = client.execute("geodesic", GOAL, timeout=20)
    time.sleep(0.5)
    killed_at = time.monotonic() - start  # s after the request: at most this into the run
    cell.procs.stop(servers[0], sig=signal.SIGKILL)
    result = run.result(timeout=40, records=True)
    assert result.succeeded, result
    rec = result.records
    t = rec["time"].reshape(-1)
    moving = np.linalg.norm(rec["measured"][:, :3] - np.array(GOAL.position), axis=1) > MOVING
    # No fresh answer for 50 ms (the stale budget) shows as a zero target twist while moving.
    # On a shared 2-core machine a busy moment makes short stale runs with or without a kill,
    # so the bound is on the longest run around the kill (docs/reliability.md has figures).
    window = moving & (t > killed_at - 0.4) & (t < killed_at + 0.6)
    stale = (np.linalg.norm(rec["target"], axis=1) == 0.0) & window
    assert window.sum() >= 50, (window.sum(), killed_at)  # 100 Hz records
    longest = longest_run(stale) * RECORD_PERIOD
    assert longest <= MAX_STALE_RUN, f"stale {longest:.2f} s at {t[stale]}; killed at {killed_at}"
    assert len(versions(client)) == 1
