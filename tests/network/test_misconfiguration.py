"""Misconfiguration is input: each mistake ends quickly with a message naming the setting.

Real `rsds` processes against a real router (Zenoh's router mode) on loopback ports of this
module's own; routers of a multi-host cell linked over TLS on loopback."""

from __future__ import annotations

import socket
import time

import pytest

from services.launcher import free_port
from tests.conftest import Processes, wait_until
from tests.network.cell import (
    MULTI_HOST_ROUTER,
    OneHostCell,
    base_env,
    make_cell,
    raw_session,
    router_env,
    rsds,
)

pytestmark = pytest.mark.timeout(180)

FAIL_WITHIN = 10.0  # s: the client config gives up after 5 s (deploy/service.json5)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    cell = OneHostCell(tmp_path_factory.mktemp("cell"))
    try:
        cell.start_router()
        wait_until(lambda: _listening(cell.port), 30.0, what="router listening")
        yield cell
    finally:
        cell.close()


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), 0.5).close()
        return True
    except OSError:
        return False


def fails(env: dict, *args: str) -> str:
    start = time.monotonic()
    done = rsds(env, *args, timeout=60)
    assert time.monotonic() - start < FAIL_WITHIN + 10  # + the interpreter's start
    assert done.returncode != 0, done.stdout
    return done.stderr


def test_router_is_healthy_and_a_valid_client_connects(cell):
    done = rsds(cell.env(), "health", "router", "--timeout", "10")
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("setting, value, words", [
    ("RSDS_ZENOH_PASSWORD", "wrong", ["refused the session", "user 'client'", "password"]),
    ("RSDS_ZENOH_CONNECT", "tcp/127.0.0.1:{free}", ["cannot be reached", "RSDS_ZENOH_CONNECT",
                                                    "rsds up router"]),
    ("RSDS_ZENOH_CONNECT", "tcp/127.0.0.1:port", ["does not parse", "RSDS_ZENOH_CONNECT"]),
    ("RSDS_ZENOH_USER", "client", ["RSDS_ZENOH_PASSWORD"]),  # a user without a password
])
def test_client_misconfiguration_names_the_setting(cell, setting, value, words):
    env = cell.env()
    env[setting] = value.format(free=free_port())
    if setting == "RSDS_ZENOH_PASSWORD":
        env["RSDS_ZENOH_USER"] = "client"
    message = fails(env, "skills")
    for word in words:
        assert word in message, message


def test_router_on_a_port_in_use_says_so(cell, tmp_path):
    procs = Processes(router_env(cell.base, cell.dir, [f"tcp/127.0.0.1:{cell.port}"]), tmp_path)
    try:
        second = procs.start("serve", "router", name="second-router")
        assert second.wait(30) != 0
        log = second.log_path.read_text()
        assert "cannot listen on" in log and f"127.0.0.1:{cell.port}" in log, log
    finally:
        procs.stop_all()


def test_router_missing_cell_folder_names_the_variable(cell, tmp_path):
    env = router_env(cell.base, tmp_path / "nowhere", [f"tcp/127.0.0.1:{free_port()}"])
    message = fails(env, "serve", "router")
    assert "RSDS_CELL_DIR" in message and "users.txt" in message, message


def test_routers_link_over_tls_and_a_foreign_certificate_is_named(tmp_path):
    """Two hosts' routers of one cell linked by TLS carry a query; a router whose certificate
    comes from another CA gets no link, and its log says why."""
    cell = make_cell(tmp_path / "cell", "a=127.0.0.1", "b=127.0.0.1")
    other = make_cell(tmp_path / "other", "c=127.0.0.1")
    base = base_env(tmp_path)
    a, b, c, tls_a = free_port(), free_port(), free_port(), free_port()
    procs = Processes(base, tmp_path)
    try:
        procs.env = router_env(base, cell / "a", [f"tcp/127.0.0.1:{a}", f"tls/127.0.0.1:{tls_a}"],
                               config=MULTI_HOST_ROUTER)
        procs.start("serve", "router", name="router-a")
        procs.env = router_env(base, cell / "b", [f"tcp/127.0.0.1:{b}"],
                               [f"tls/127.0.0.1:{tls_a}"], config=MULTI_HOST_ROUTER)
        procs.start("serve", "router", name="router-b")
        procs.env = router_env(base, other / "c", [f"tcp/127.0.0.1:{c}"],
                               [f"tls/127.0.0.1:{tls_a}"], config=MULTI_HOST_ROUTER)
        foreign = procs.start("serve", "router", name="router-c")
        wait_until(lambda: _listening(a) and _listening(b), 30.0, what="routers listening")
        with raw_session(a, cell_dir=cell / "a", identity="skill_server") as server:
            q = server.declare_queryable("rsds/skills",
                                         lambda query: query.reply(query.key_expr, b"from-a"))
            with raw_session(b, cell_dir=cell / "b", identity="client") as client:
                wait_until(lambda: [r.ok.payload.to_bytes() for r in
                                    client.get("rsds/skills", timeout=1.0) if r.ok] == [b"from-a"],
                           20.0, what="a query from host b answered on host a")
            q.undeclare()
        wait_until(lambda: "certificate does not verify" in foreign.log_path.read_text(), 20.0,
                   what="router c's log naming the certificate")
        assert f"tls/127.0.0.1:{tls_a}" in foreign.log_path.read_text()
    finally:
        procs.stop_all()
