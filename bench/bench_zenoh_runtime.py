"""The query path's system settings, side by side: Zenoh's thread pools handed over to one
worker thread (``protocol.connect.ONE_WORKER_RUNTIME``, what our services and clients use)
against Zenoh's own pools (``ZENOH_RUNTIME='()'``), and one worker with the CPU wake-up latency
held at 0 us (``realtime.hold_cpu_latency``, part of real-time mode; needs root).

Cases, in interleaved rounds: a bare echo queryable and a skill server (separate processes on a
private port, started with the case's ``$ZENOH_RUNTIME``) are queried once every 1 ms for
--seconds by a client process with the same runtime; the latency case holds its request from
this process for its round only (the request is machine-wide). Prints JSON: per case and server
the medians over rounds of the round trip's p50 and p99 (ms), the client's CPU per query (its
whole process, Zenoh's threads included), the server's CPU per query and its context switches
per query (both from /proc over the queries), and the ratios against Zenoh's pools.

    .venv/bin/python bench/bench_zenoh_runtime.py [--seconds 4] [--rounds 3] [--skill grasp]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
from _stack import REPO, cpu_seconds, private_stack
from bench_zenoh_rtt import ECHO_KEY, paced, summary, wait_echo

from protocol.connect import ONE_WORKER_RUNTIME, RUNTIME_ENV
from realtime import hold_cpu_latency, release_cpu_latency

CASES = {"one_worker": (ONE_WORKER_RUNTIME, False), "zenoh_pools": ("()", False),
         "one_worker_cpu_latency_0": (ONE_WORKER_RUNTIME, True)}  # name: (runtime, hold)
STATE = [0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0]  # a pose of the shipped grasp skill


def context_switches(pid: int) -> int:
    """Voluntary + involuntary context switches of every thread of ``pid`` so far."""
    total = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/status") as f:
                total += sum(int(line.split()[1]) for line in f
                             if line.startswith(("voluntary_ctxt", "nonvoluntary_ctxt")))
        except OSError:  # a thread that ended meanwhile
            pass
    return total


def client(target: str, skill: str, seconds: float, server_pid: int) -> dict:
    """This process as the client (run with ``--client``): one case, JSON of its figures."""
    from clients import SkillClient

    x = np.array(STATE)
    with SkillClient(timeout=1.0) as c:
        if target == "echo":
            payload = x.tobytes()
            wait_echo(c.session, payload)

            def call():
                for reply in c.session.get(ECHO_KEY, payload=payload, timeout=1.0):
                    assert reply.ok is not None
        else:
            c.wait_for(timeout=300)

            def call():
                c.velocity(skill, x)
        paced(call, 1.0)  # warm-up
        cpu0, switches0 = cpu_seconds(server_pid), context_switches(server_pid)
        rtts, missed, cpu = paced(call, seconds)
        out = summary(rtts, missed, cpu)
        out["server_cpu_us_per_query"] = (cpu_seconds(server_pid) - cpu0) / len(rtts) * 1e6
        out["server_switches_per_query"] = (context_switches(server_pid) - switches0) / len(rtts)
    return out


def one_round(runtime: str, hold: bool, skill: str, seconds: float) -> dict:
    os.environ[RUNTIME_ENV] = runtime  # the servers and the client inherit it
    pids: list[int] = []
    if hold and not hold_cpu_latency(0):
        raise SystemExit("the CPU latency case needs root (/dev/cpu_dma_latency)")
    try:
        with private_stack([sys.executable, str(REPO / "bench" / "echo_server.py"), ECHO_KEY],
                           pids=pids) as env:
            out = {}
            for target, pid in (("echo", pids[1]), ("skill_server", pids[0])):
                proc = subprocess.run(
                    [sys.executable, __file__, "--client", target, "--skill", skill,
                     "--seconds", str(seconds), "--server-pid", str(pid)],
                    env=env, capture_output=True, text=True, timeout=600)
                if proc.returncode:
                    raise RuntimeError(f"client for {target} failed: {proc.stderr[-2000:]}")
                out[target] = json.loads(proc.stdout)
            return out
    finally:
        del os.environ[RUNTIME_ENV]
        release_cpu_latency()


KEYS = ("p50_ms", "p99_ms", "client_cpu_us_per_query", "server_cpu_us_per_query",
        "server_switches_per_query")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="queries per case and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--skill", default="grasp")
    parser.add_argument("--client", choices=("echo", "skill_server"), help=argparse.SUPPRESS)
    parser.add_argument("--server-pid", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.client:
        print(json.dumps(client(args.client, args.skill, args.seconds, args.server_pid)))
        return 0
    rounds = {name: [] for name in CASES}
    load = [os.getloadavg()]
    for _ in range(args.rounds):
        for name, (runtime, hold) in CASES.items():
            rounds[name].append(one_round(runtime, hold, args.skill, args.seconds))
    load.append(os.getloadavg())
    targets = ("echo", "skill_server")
    result = {name: {target: {k: float(np.median([r[target][k] for r in runs])) for k in KEYS}
                     for target in targets}
              for name, runs in rounds.items()}
    for name in ("one_worker", "one_worker_cpu_latency_0"):
        result[f"{name}_over_zenoh_pools"] = {
            target: {k: result[name][target][k] / result["zenoh_pools"][target][k]
                     for k in KEYS} for target in targets}
    for name in CASES:
        result[name]["p50_ratio_skill_server_over_echo"] = (
            result[name]["skill_server"]["p50_ms"] / result[name]["echo"]["p50_ms"])
    result.update(skill=args.skill, seconds_each=args.seconds, rounds=args.rounds,
                  loadavg_start_end=load, time_utc=time.strftime("%Y-%m-%d %H:%M", time.gmtime()))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
