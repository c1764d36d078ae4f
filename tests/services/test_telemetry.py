"""Telemetry: the meters and the frame schema, then real services publishing frames that
`rsds stats --once` prints and a `TelemetryFeed` reads."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from protocol import ProtocolError, encode
from protocol.telemetry import parse_frame, percentiles_ms, telemetry_enabled
from services.telemetry import LoopMeter, SkillMeters, Window
from tests.conftest import REPO, wait_until

START_TIMEOUT = 120  # s: services import torch and PyBullet on a shared machine


def test_a_window_returns_each_sample_once_and_keeps_the_newest_when_it_wraps():
    w = Window(size=8)
    for v in range(5):
        w.record(float(v))
    assert w.take() == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert w.take() == []
    for v in range(5, 25):
        w.record(float(v))
    assert w.take() == [float(v) for v in range(17, 25)]  # the newest 8 of 20


def test_percentiles_match_numpy_and_say_when_there_are_none():
    values = np.random.default_rng(0).exponential(1e-3, 1000)
    got = percentiles_ms(list(values))
    assert got["n"] == 1000
    assert got["p50"] == pytest.approx(np.percentile(values, 50) * 1e3)
    assert got["p99"] == pytest.approx(np.percentile(values, 99) * 1e3)
    assert percentiles_ms([]) == {"p50": None, "p99": None, "n": 0}


def test_skill_meters_give_rates_per_period_and_errors_by_code():
    meters = SkillMeters()
    for _ in range(50):
        meters.skill("grasp").record(2, 1e-4, 3e-4)
    meters.error("grasp", "invalid_argument")
    meters.error(None, "not_found")  # a query naming no hosted skill makes no meter
    frame = meters.frame({"grasp": 3, "geodesic": 1}, period_s=0.5)
    grasp = frame["skills"]["grasp"]
    assert grasp["model_version"] == 3
    assert grasp["queries_per_s"] == 100 and grasp["states_per_s"] == 200
    assert grasp["compute_ms"]["p50"] == pytest.approx(0.1)
    assert grasp["round_trip_ms"]["p99"] == pytest.approx(0.3)
    assert grasp["errors"] == {"invalid_argument": 1}
    assert frame["skills"]["geodesic"]["queries_per_s"] == 0
    assert frame["errors"] == {"not_found": 1}
    again = meters.frame({"grasp": 3}, period_s=1.0)["skills"]["grasp"]
    assert again["queries_per_s"] == 0 and again["compute_ms"]["n"] == 0  # deltas, not totals


def test_the_loop_meter_counts_ticks_answers_and_stale_ones():
    meter = LoopMeter()
    meter.ticks += 1000
    meter.answer(4e-4, stale=False)
    meter.answer(9e-4, stale=True)
    meter.lost += 2
    frame = meter.frame(overruns=3, period_s=1.0)
    assert frame["tick_rate_hz"] == 1000 and frame["overruns"] == 3
    assert frame["answers_per_s"] == 2 and frame["stale_answers"] == 1
    assert frame["lost_queries"] == 2 and frame["answer_latency_ms"]["n"] == 2
    assert meter.frame(overruns=3, period_s=1.0)["overruns"] == 0


def test_a_frame_is_checked_before_it_is_trusted():
    good = {"service": "trainer", "instance": "abc", "time": 1.0, "period_s": 1.0,
            "queued": [], "running": [], "queue_size": 8}
    assert parse_frame(encode(good))["queue_size"] == 8
    with pytest.raises(ProtocolError, match="lacks field"):
        parse_frame(encode({k: v for k, v in good.items() if k != "running"}))
    with pytest.raises(ProtocolError, match="instance must be a string"):
        parse_frame(encode({**good, "instance": 3}))
    with pytest.raises(ProtocolError):
        parse_frame(b"\x00not msgpack")
    assert not telemetry_enabled({"RSDS_TELEMETRY": "0"})
    assert telemetry_enabled({})


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_services_publish_frames_that_rsds_stats_prints(processes, zenoh_env):
    from clients import InvalidRequest, SkillClient
    from clients.telemetry import TelemetryFeed

    processes.start("serve", "skill-server", name="skill_server")
    processes.start("serve", "sim", name="sim")
    with SkillClient(timeout=5.0) as client, TelemetryFeed(client) as feed:
        client.wait_for("skill_server", "sim", timeout=START_TIMEOUT)
        assert feed.wait("skill_server", "sim", timeout=30)
        x = [0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0]
        for _ in range(200):
            client.velocity("geodesic", x)
        with pytest.raises(InvalidRequest):
            client.velocity("geodesic", [0.4, 0.1, 0.3, 2.0, 0.0, 0.0, 0.0])  # off the sphere

        def counted():
            view = feed.latest("skill_server")
            geo = view.frame["skills"]["geodesic"] if view and view.frame else {}
            return geo if geo.get("errors") and geo.get("queries_per_s") else None

        geo = wait_until(counted, 10, 0.1, "the queries in a frame")
        assert geo["errors"] == {"invalid_argument": 1}
        assert geo["compute_ms"]["p50"] > 0 and geo["round_trip_ms"]["p99"] >= \
            geo["compute_ms"]["p50"]
        sim = feed.latest("sim").frame
        assert sim["tick_rate_hz"] > 100 and sim["execution"] is None
    done = subprocess.run([sys.executable, "-m", "apps.cli", "stats", "--once", "--services",
                           "sim", "skill_server"], env=zenoh_env, cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert any(line.startswith("sim ") and " Hz overruns " in line and "idle" in line
               for line in lines), done.stdout
    assert any(line.startswith("skill_server ") and "geodesic v1" in line and "grasp v" in line
               for line in lines), done.stdout
