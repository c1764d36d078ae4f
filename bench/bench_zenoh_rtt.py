"""Zenoh round trip client -> skill server -> client, paced at 1 kHz, beside a bare echo.

Starts a skill server and a bare echo queryable as separate processes on a private port, then
from this process sends one query every 1 ms for --seconds to each (in alternating 1 s blocks,
same run), and prints JSON: p50, p99, max round trip (ms) and missed 1 ms deadlines for
  - "echo":            a raw Zenoh get of a 7-double payload to the echo queryable;
  - "skill_velocity":  SkillClient.velocity("geodesic", x) (encode, validate, compute, decode);
and the ratio of their medians.

    .venv/bin/python bench/bench_zenoh_rtt.py [--seconds 10] [--skill geodesic]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from _stack import REPO, private_stack, realtime

from clients import SkillClient

PERIOD = 1e-3  # s
ECHO_KEY = "bench/echo"  # no key of the protocol (protocol/keys.py): only the echo answers


def paced(fn, seconds: float) -> tuple[np.ndarray, int]:
    """Call fn() every PERIOD for `seconds`: (round trips in s, calls that overran their slot)."""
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
    return rtts, missed


def summary(rtts: np.ndarray, missed: int) -> dict:
    ms = rtts * 1e3
    return {"queries": int(len(ms)), "p50_ms": float(np.median(ms)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "mean_ms": float(ms.mean()), "missed_deadlines": int(missed)}


def interleaved(cases: dict, seconds: float, block: float = 1.0) -> dict:
    """Run the cases in alternating blocks of `block` s, `seconds` each in all, so that load from
    elsewhere on a shared machine falls on all of them alike."""
    rtts = {name: [] for name in cases}
    missed = dict.fromkeys(cases, 0)
    for _ in range(max(1, int(round(seconds / block)))):
        for name, fn in cases.items():
            r, m = paced(fn, block)
            rtts[name].append(r)
            missed[name] += m
    return {name: summary(np.concatenate(rtts[name]), missed[name]) for name in cases}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--skill", default="geodesic")
    parser.add_argument("--warmup", type=float, default=1.0)
    parser.add_argument("--realtime-priority", type=int, default=0, metavar="N",
                        help="run this process and the services under SCHED_FIFO at N (needs root)")
    args = parser.parse_args(argv)
    applied = realtime(args.realtime_priority)

    with private_stack([sys.executable, str(REPO / "bench" / "echo_server.py"), ECHO_KEY]), \
            SkillClient(timeout=1.0) as client:
        client.wait_for(timeout=120)
        session = client.session
        x = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])
        payload = x.tobytes()
        deadline = time.monotonic() + 30
        while True:
            replies = list(session.get(ECHO_KEY, payload=payload, timeout=1.0))
            if replies and replies[0].ok is not None:
                break
            if time.monotonic() > deadline:
                raise RuntimeError("echo server not answering")
            time.sleep(0.1)

        def echo():
            for reply in session.get(ECHO_KEY, payload=payload, timeout=1.0):
                assert reply.ok is not None

        def velocity():
            client.velocity(args.skill, x)

        paced(echo, args.warmup)
        paced(velocity, args.warmup)
        results = interleaved({"echo": echo, "skill_velocity": velocity}, args.seconds)
    results["p50_ratio_velocity_over_echo"] = (results["skill_velocity"]["p50_ms"]
                                               / results["echo"]["p50_ms"])
    results["skill"] = args.skill
    results["realtime_priority"] = args.realtime_priority if applied else 0
    results["seconds_each"] = args.seconds
    results["period_ms"] = PERIOD * 1e3
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
