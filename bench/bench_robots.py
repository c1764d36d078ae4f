"""Robots per skill server: N robot loops, each its own process querying a learned skill at
1 kHz, against one skill server process.

For each N in --robots (default 1 2 4 8 16) it starts N robot processes, which all begin their
loops at the same instant and run for --seconds: one `SkillClient.velocity(skill, x)` per
1 ms slot (x a little different for each robot), as a robot's controller would. Prints JSON
per N: p50 / p99 / max round trip (ms) over every robot's queries, the worst robot's p99,
errors (any exception: timeouts included), missed 1 ms deadlines, queries per second served,
and where the time goes: the CPU share of the skill server and of all robot processes together
(/proc), and the cores the machine has. Then the largest N with p99 <= 2 ms and no error.
With --realtime-priority N the server and every robot run in real-time mode (SCHED_FIFO at N
and the CPU wake-up latency held: ``realtime``; needs root).

    .venv/bin/python bench/bench_robots.py [--seconds 5] [--skill grasp] [--robots 1 2 4 8 16]
                                           [--realtime-priority N]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
from _stack import cpu_seconds, private_stack, realtime

from clients import SkillClient
from realtime import priority_from_env, set_realtime_priority

PERIOD = 1e-3  # s
P99_TARGET_MS = 2.0
START_DELAY = 15.0  # s for every robot process to import, connect and warm up before the start,
START_DELAY_PER_ROBOT = 2.0  # s more per robot (they start at once on a small machine)
TIMEOUT = 1.0  # s of each query


def robot_loop(skill: str, index: int, start_at: float, seconds: float) -> dict:
    """One robot: a 1 kHz query loop from the wall-clock instant `start_at` (the other robots'
    too); its round trips, errors and missed deadlines."""
    x = np.array([0.4 + 0.001 * index, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])
    n = int(seconds / PERIOD)
    rtts = np.full(n, np.nan)
    errors: dict[str, int] = {}
    missed = 0
    priority = priority_from_env()  # the benchmark's --realtime-priority
    if priority:  # before the session opens, so that Zenoh's thread inherits it
        set_realtime_priority(priority)
    with SkillClient(timeout=TIMEOUT) as client:
        client.wait_for(timeout=max(1.0, start_at - time.time()))
        while time.time() < start_at - 0.5:  # warm the path until just before the start
            client.velocity(skill, x)
            time.sleep(PERIOD)
        late = max(0.0, time.time() - start_at)
        time.sleep(max(0.0, start_at - time.time()))
        start = time.perf_counter()
        for i in range(n):
            # sleep to the slot, no spinning: N robots spinning on 2 cores would take the
            # server's time (a real controller sleeps on its clock too)
            time.sleep(max(0.0, start + i * PERIOD - time.perf_counter()))
            slot = start + i * PERIOD
            t0 = time.perf_counter()
            try:
                client.velocity(skill, x)
            except Exception as exc:  # every failure counts: the target is zero of them
                errors[type(exc).__name__] = errors.get(type(exc).__name__, 0) + 1
            t1 = time.perf_counter()
            rtts[i] = t1 - t0
            missed += t1 > slot + PERIOD
        loop_s = time.perf_counter() - start
    return {"rtts_ms": (rtts * 1e3).round(4).tolist(), "errors": errors, "missed": int(missed),
            "late_start_s": late, "loop_s": loop_s}


def run_robots(n: int, skill: str, seconds: float, server_pid: int) -> dict:
    start_at = time.time() + START_DELAY + START_DELAY_PER_ROBOT * n
    procs = [subprocess.Popen([sys.executable, __file__, "--robot", str(i), "--skill", skill,
                               "--start-at", repr(start_at), "--seconds", str(seconds)],
                              stdout=subprocess.PIPE, text=True) for i in range(n)]
    time.sleep(max(0.0, start_at - time.time()))
    server0 = cpu_seconds(server_pid)
    robots0 = [_cpu_or_zero(p.pid) for p in procs]
    t0 = time.monotonic()
    time.sleep(seconds * 0.9)  # the window: inside every robot's loop
    window = time.monotonic() - t0
    server_share = (cpu_seconds(server_pid) - server0) / window
    robots_share = sum(_cpu_or_zero(p.pid) - c for p, c in zip(procs, robots0, strict=True))
    robots_share /= window
    results = []
    for p in procs:
        out, _ = p.communicate(timeout=seconds + 120)
        if p.returncode != 0:
            raise RuntimeError(f"a robot process failed (exit {p.returncode})")
        results.append(json.loads(out))
    rtts = np.concatenate([r["rtts_ms"] for r in results])
    errors: dict[str, int] = {}
    for r in results:
        for name, count in r["errors"].items():
            errors[name] = errors.get(name, 0) + count
    return {"robots": n, "queries": int(rtts.size), "p50_ms": float(np.median(rtts)),
            "p99_ms": float(np.percentile(rtts, 99)), "max_ms": float(rtts.max()),
            "worst_robot_p99_ms": max(float(np.percentile(r["rtts_ms"], 99)) for r in results),
            "errors": sum(errors.values()), "errors_by_kind": errors,
            "missed_deadlines": sum(r["missed"] for r in results),
            "served_per_s": float(rtts.size / max(r["loop_s"] for r in results)),
            "late_starts": sum(r["late_start_s"] > 0 for r in results),
            "cpu_share_skill_server": server_share, "cpu_share_all_robots": robots_share}


def _cpu_or_zero(pid: int) -> float:
    try:
        return cpu_seconds(pid)
    except OSError:  # the process is gone
        return 0.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--skill", default="grasp")
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--robot", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--start-at", type=float, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--realtime-priority", type=int, default=0, metavar="N",
                        help="server and robots in real-time mode at SCHED_FIFO N (needs root)")
    args = parser.parse_args(argv)
    if args.robot is not None:  # one robot process, started by the benchmark below
        print(json.dumps(robot_loop(args.skill, args.robot, args.start_at, args.seconds)))
        return 0
    applied = realtime(args.realtime_priority)  # the server and the robots inherit it
    pids: list[int] = []
    with private_stack(pids=pids), SkillClient(timeout=TIMEOUT) as client:
        client.wait_for(timeout=300)
        client.velocity(args.skill, [0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])  # compiled, loaded
        runs = [run_robots(n, args.skill, args.seconds, pids[0]) for n in args.robots]
    ok = [r["robots"] for r in runs if r["p99_ms"] <= P99_TARGET_MS and r["errors"] == 0]
    print(json.dumps({"skill": args.skill, "seconds": args.seconds, "cores": os.cpu_count(),
                      "realtime_priority": args.realtime_priority if applied else 0,
                      "load_average": os.getloadavg(), "runs": runs,
                      "largest_n_p99_within_2ms_no_errors": max(ok, default=0)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
