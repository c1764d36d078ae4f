"""Who may do what in a cell: real router, real skill server, bare Zenoh sessions as intruders.

One router (`rsds serve router`, Zenoh's router mode with deploy/access_control.json5) on a
loopback port of this module's own, the skill server behind it as identity `skill_server`."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh

from tests.conftest import wait_until
from tests.network.cell import OneHostCell, raw_session
from tests.services.trainer_helpers import POSE_GOAL, STARTUP_TIMEOUT, geodesic_bytes

pytestmark = pytest.mark.timeout(180)

STATE = [0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0]
REFUSAL_WAIT = 1.5  # s: the skill server swaps an accepted model well within this (docs)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    cell = OneHostCell(tmp_path_factory.mktemp("cell"))
    try:
        cell.start_router()
        cell.start("serve", "skill-server", name="skill-server")
        with cell.client() as client:
            client.wait_for("skill_server", timeout=STARTUP_TIMEOUT)
        yield cell
    finally:
        cell.close()


def served(cell) -> dict[str, int]:
    with cell.client() as client:
        return {s.name: s.model_version for s in client.skills()}


def test_peer_without_credentials_gets_nothing_and_changes_nothing(cell):
    before = served(cell)
    with pytest.raises(zenoh.ZError):  # client mode: the router refuses the session outright
        raw_session(cell.port)
    # peer mode opens a session of its own, but the router never lets it in
    with raw_session(cell.port, mode="peer") as intruder:
        assert list(intruder.get("rsds/**", timeout=1.0)) == []
        assert list(intruder.liveliness().get("rsds/alive/**", timeout=1.0)) == []
        intruder.put("rsds/model/intruder", geodesic_bytes("intruder", 99))
        intruder.put("rsds/model/geodesic", geodesic_bytes("geodesic", 99))
        time.sleep(REFUSAL_WAIT)
    assert served(cell) == before


def test_client_identity_may_query_but_not_publish_models(cell):
    before = served(cell)
    with raw_session(cell.port, cell_dir=cell.dir, identity="client") as client:
        replies = list(client.get("rsds/skills", timeout=5.0))
        assert replies and replies[0].ok is not None  # it may query
        client.put("rsds/model/geodesic", geodesic_bytes("geodesic", 99, speed=2.0))
        client.put("rsds/model/intruder", geodesic_bytes("intruder", 99))
        time.sleep(REFUSAL_WAIT)
    assert served(cell) == before
    with cell.client() as c:
        assert c.velocity_with_version("geodesic", STATE).model_version == before["geodesic"]


@pytest.mark.parametrize("identity", ["client", "skill_server"])
def test_only_the_simulator_identity_answers_robot_keys(cell, identity):
    def answers(who: str) -> list:
        with raw_session(cell.port, cell_dir=cell.dir, identity=who) as fake:
            q = fake.declare_queryable("rsds/robot/panda/state",
                                       lambda query: query.reply(query.key_expr, b"fake"))
            time.sleep(0.5)
            with raw_session(cell.port, cell_dir=cell.dir, identity="client") as asker:
                got = [r.ok.payload.to_bytes() for r in
                       asker.get("rsds/robot/panda/state", timeout=1.0) if r.ok is not None]
            q.undeclare()
            return got

    assert answers(identity) == []
    assert answers("sim") == [b"fake"]  # the same code with the simulator's identity works


def test_a_request_over_its_cap_gets_an_error_reply_naming_the_cap(cell):
    with raw_session(cell.port, cell_dir=cell.dir, identity="client") as client:
        replies = list(client.get("rsds/skills", payload=b"\x80" + b" " * 5000, timeout=5.0))
        (reply,) = replies
        assert reply.err is not None and b"4096-byte cap" in reply.err.payload.to_bytes()
        ok = list(client.get("rsds/skills", payload=b"\x80", timeout=5.0))  # still serving
        assert ok and ok[0].ok is not None


def test_model_published_by_the_trainer_identity_is_served(cell):
    version = served(cell)["geodesic"] + 1
    with raw_session(cell.port, cell_dir=cell.dir, identity="trainer") as trainer:
        trainer.put("rsds/model/geodesic", geodesic_bytes("geodesic", version, speed=0.7))
        with cell.client() as client:
            reply = wait_until(
                lambda: (r := client.velocity_with_version("geodesic", STATE)).model_version
                == version and r, 10.0, what=f"geodesic version {version} served")
    # the trainer's field (0.7 m/s, slowed within 5 cm of the goal), not the built-in 0.25 m/s
    distance = np.linalg.norm(np.subtract(STATE[:3], POSE_GOAL[:3]))
    assert np.linalg.norm(reply.xdot) == pytest.approx(0.7 * np.tanh(distance / 0.05), rel=1e-3)
