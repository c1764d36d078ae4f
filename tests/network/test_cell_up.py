"""`rsds up` on a cell host: the router alone or with a subset of services, under the real
supervisor; plain `rsds up` stays the single-host stack (the router is in a profile)."""

from __future__ import annotations

import pytest

from services.launcher import Stack, load_compose
from tests.network.cell import OneHostCell, rsds
from tests.services.trainer_helpers import STARTUP_TIMEOUT

pytestmark = pytest.mark.timeout(180)


def test_plain_up_is_the_single_host_stack(tmp_path):
    assert load_compose()["router"].profiles == ("cell",)
    conf = Stack(tmp_path).write_config().read_text()
    assert "[program:skill-server]" in conf and "[program:router]" not in conf
    assert "[program:router]" in Stack(tmp_path).write_config(["router"]).read_text()


def test_up_runs_the_router_with_a_subset_and_down_stops_it(tmp_path):
    cell = OneHostCell(tmp_path)
    root = tmp_path / "host"
    root.mkdir()
    env = dict(cell.env(), RSDS_ROUTER_LISTEN=f"tcp/127.0.0.1:{cell.port}")
    up = rsds(env, "--root", str(root), "up", "--detach", "router", "skill-server")
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        health = rsds(cell.env(), "health", "skill_server", "--timeout", str(STARTUP_TIMEOUT))
        assert health.returncode == 0, health.stderr
        assert rsds(cell.env(), "health", "router").returncode == 0
        skills = rsds(cell.env(), "skills")
        assert skills.returncode == 0 and "geodesic" in skills.stdout, skills.stderr
        names = {p["name"] for p in Stack(root).processes()}
        assert names == {"router", "skill-server"}
    finally:
        down = rsds(env, "--root", str(root), "down")
    assert down.returncode == 0 and "stopped" in down.stdout
