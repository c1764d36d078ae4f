"""Zenoh round trip client -> skill server -> client, paced at 1 kHz, beside a bare echo.

Starts a skill server and a bare echo queryable as separate processes on a private port, then
from this process sends one query every 1 ms for --seconds to each (one after the other, same
run), and prints JSON: p50, p99, max round trip (ms) and missed 1 ms deadlines for
  - "echo":            a raw Zenoh get of a 7-double payload to the echo queryable;
  - "skill_velocity":  SkillClient.velocity("geodesic", x) (encode, validate, compute, decode);
and the ratio of their medians.

    .venv/bin/python bench/bench_zenoh_rtt.py [--seconds 10] [--skill geodesic]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from clients import SkillClient  # noqa: E402
from services.protocol.config import write_config  # noqa: E402

PERIOD = 1e-3  # s


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def paced(fn, seconds: float) -> dict:
    """Call fn() every PERIOD for `seconds`; a call that does not end within its slot is missed."""
    n = int(seconds / PERIOD)
    rtts = np.empty(n)
    missed = 0
    start = time.perf_counter()
    for i in range(n):
        slot = start + i * PERIOD
        while time.perf_counter() < slot:  # spin the last part: sleep() is too coarse for 1 ms
            remaining = slot - time.perf_counter()
            if remaining > 3e-4:
                time.sleep(remaining - 2e-4)
        t0 = time.perf_counter()
        fn()
        t1 = time.perf_counter()
        rtts[i] = t1 - t0
        if t1 > slot + PERIOD:
            missed += 1
    ms = rtts * 1e3
    return {"queries": n, "p50_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "mean_ms": float(ms.mean()), "missed_deadlines": missed}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--skill", default="geodesic")
    parser.add_argument("--warmup", type=float, default=1.0)
    args = parser.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="rsds-bench-"))
    conf = write_config(tmp / "zenoh.json5", free_port())
    env = dict(os.environ, RSDS_ZENOH_CONFIG=str(conf), RSDS_PREFIX="bench", PYTHONPATH=str(REPO),
               RSDS_MODELS=str(tmp / "models"), RSDS_LOG_LEVEL="WARNING")
    os.environ.update(RSDS_ZENOH_CONFIG=str(conf), RSDS_PREFIX="bench")
    procs = [
        subprocess.Popen([sys.executable, "-m", "services.cli", "serve", "skill-server"], env=env),
        subprocess.Popen([sys.executable, str(REPO / "bench" / "echo_server.py"), "bench/echo"], env=env),
    ]
    try:
        with SkillClient(timeout=1.0) as client:
            client.wait_for(timeout=120)
            session = client.session
            x = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])
            payload = x.tobytes()
            deadline = time.monotonic() + 30
            while True:
                replies = list(session.get("bench/echo", payload=payload, timeout=1.0))
                if replies and replies[0].ok is not None:
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError("echo server not answering")
                time.sleep(0.1)

            def echo():
                for reply in session.get("bench/echo", payload=payload, timeout=1.0):
                    assert reply.ok is not None

            def velocity():
                client.velocity(args.skill, x)

            paced(echo, args.warmup)
            paced(velocity, args.warmup)
            results = {"echo": paced(echo, args.seconds), "skill_velocity": paced(velocity, args.seconds)}
        results["p50_ratio_velocity_over_echo"] = results["skill_velocity"]["p50_ms"] / results["echo"]["p50_ms"]
        results["seconds_each"] = args.seconds
        results["period_ms"] = PERIOD * 1e3
        print(json.dumps(results, indent=2))
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
