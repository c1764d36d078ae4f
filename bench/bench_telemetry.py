"""What telemetry costs the velocity query: its round trip with telemetry on and off, side by side.

Starts skill servers, each on a private Zenoh port of its own, some as usual (telemetry on:
meters on the query path, a frame a second) and as many with ``RSDS_TELEMETRY=0``; then from
this process queries each every 1 ms in alternating 1 s blocks (bench_zenoh_rtt.py's pacing), so
load from elsewhere on a shared machine falls on all alike. Two servers of each kind by default,
started and queried in the order on, off, off, on: what differs between two processes of the
same code (where the scheduler puts them, which session came first) is then in both kinds, and
``process_spread_ms`` says how large it is beside the cost measured. Prints JSON: p50, p99, max
round trip (ms) of each server, each kind's mean p50 and the cost of telemetry as a fraction of
the median (target <= 2%). Beside it, the meters' own cost per query measured in this process
(the work telemetry adds, free of the processes' differences). It also reads one telemetry
frame of a server that publishes them, as a check that the meters were on the path measured,
and checks that the "off" servers publish nothing.

    .venv/bin/python bench/bench_telemetry.py [--seconds 20] [--pairs 2] [--skill geodesic]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
from _stack import REPO, realtime
from bench_zenoh_rtt import interleaved, paced

from clients import SkillClient
from clients.telemetry import TelemetryFeed
from protocol.config import ENV_CONFIG, ENV_PREFIX
from protocol.telemetry import ENV_TELEMETRY
from services.launcher import private_env
from services.telemetry import SkillMeters


def _server(stack: ExitStack, name: str, telemetry: bool) -> dict:
    """A skill server on a port and prefix of its own; stopped when ``stack`` closes."""
    env = private_env(Path(tempfile.mkdtemp(prefix=f"rsds-bench-telemetry-{name}-")),
                      prefix=f"bench{name}", log_level="WARNING")
    env[ENV_TELEMETRY] = "1" if telemetry else "0"
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "serve", "skill-server"], env=env,
                            cwd=REPO)

    def stop():
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()

    stack.callback(stop)
    return env


def meter_cost_us(n: int = 200_000) -> float:
    """What the skill server adds to one query with telemetry on, in this process: the three
    clock reads and the meter update of `_VelocityWorker._answer` (µs per query)."""
    meters, clock = SkillMeters(), time.perf_counter
    start = clock()
    for _ in range(n):
        t0 = clock()
        t1 = clock()
        meters.skill("geodesic").record(1, t1 - t0, clock() - t0)
    return (clock() - start) / n * 1e6


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="seconds of queries each")
    parser.add_argument("--skill", default="geodesic")
    parser.add_argument("--pairs", type=int, default=2,
                        help="servers of each kind (default 2: on, off, off, on)")
    parser.add_argument("--warmup", type=float, default=2.0)
    parser.add_argument("--realtime-priority", type=int, default=0, metavar="N")
    args = parser.parse_args(argv)
    applied = realtime(args.realtime_priority)
    x = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])
    # on, off, off, on, on, off, ...: each kind as often first as second
    order = [(i, on) for i in range(args.pairs)
             for on in ((True, False) if i % 2 == 0 else (False, True))]
    with ExitStack() as stack:
        clients = {}
        for i, on in order:
            name = f"{'on' if on else 'off'}{i}"
            env = _server(stack, name, on)
            clients[name] = stack.enter_context(
                SkillClient(config=env[ENV_CONFIG], prefix=env[ENV_PREFIX], timeout=1.0))
        for client in clients.values():
            client.wait_for(timeout=180)
        cases = {name: (lambda c=c: c.velocity(args.skill, x)) for name, c in clients.items()}
        for fn in cases.values():
            paced(fn, args.warmup)
        feed = stack.enter_context(TelemetryFeed(clients["on0"]))
        results = {"servers": interleaved(cases, args.seconds)}
        paced(cases["on0"], 2.2)  # a whole frame period of on0's queries: its frame counts them
        frame = feed.latest("skill_server")
        off_feeds = [stack.enter_context(TelemetryFeed(c)) for n, c in clients.items()
                     if n.startswith("off")]
        time.sleep(2.5)  # more than a frame's period
        off_quiet = all(not f.services() or not any(v.frame for v in f.services())
                        for f in off_feeds)
    p50 = {kind: [r["p50_ms"] for n, r in results["servers"].items() if n.startswith(kind)]
           for kind in ("on", "off")}
    on, off = float(np.mean(p50["on"])), float(np.mean(p50["off"]))
    results["telemetry_on_p50_ms"], results["telemetry_off_p50_ms"] = on, off
    results["cost_p50_ms"] = on - off
    results["cost_fraction_of_median"] = (on - off) / off
    results["process_spread_ms"] = max(max(v) - min(v) for v in p50.values())
    results["meter_cost_us_in_process"] = meter_cost_us()
    results["meter_cost_fraction_of_median"] = results["meter_cost_us_in_process"] / (off * 1e3)
    results["server_frame"] = frame.frame["skills"].get(args.skill) if frame else None
    results["off_servers_published_nothing"] = off_quiet
    results["skill"] = args.skill
    results["seconds_each"] = args.seconds
    results["realtime_priority"] = args.realtime_priority if applied else 0
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
