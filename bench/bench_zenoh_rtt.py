"""Zenoh round trip client -> skill server -> client, paced at 1 kHz, beside a bare echo.

Starts a skill server and a bare echo queryable as separate processes on a private port, then
from this process sends one query every 1 ms for --seconds to each case (in alternating 1 s
blocks, same run), and prints JSON: p50, p99, max round trip (ms), missed 1 ms deadlines and
the client's own CPU per query (this process, every thread: Zenoh's included) for
  - "echo":            a raw Zenoh get of a 7-double payload to the echo queryable;
  - "skill_velocity":  SkillClient.velocity(skill, x), the skill server alone on its port;
  - "skill_velocity_session_get": the same query the way the client made it before it
                       declared queriers (session.get, then a full decode of every reply);
  - with --stack, "stack_velocity": SkillClient.velocity(skill, x) to the skill server of
                       `rsds up` (every service of compose.yaml, no execution), and the CPU
                       share of each of its services (/proc), idle before the queries and
                       over the run;
and the ratios of their medians.

    .venv/bin/python bench/bench_zenoh_rtt.py [--seconds 10] [--skill geodesic] [--stack]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time

import numpy as np
from _stack import REPO, cpu_seconds, private_stack, realtime, rsds_up

from clients import SkillClient
from protocol import decode_array, encode_with_array
from protocol.config import ENV_CONFIG, ENV_PREFIX

PERIOD = 1e-3  # s
ECHO_KEY = "bench/echo"  # no key of the protocol (protocol/keys.py): only the echo answers
IDLE_WINDOW = 5.0  # s of the stack idle, measured before any query


def paced(fn, seconds: float) -> tuple[np.ndarray, int, np.ndarray]:
    """Call fn() every PERIOD for `seconds`: (round trips in s, calls that overran their slot,
    CPU seconds inside each call (n, 2): this process's (every thread), the calling thread's)."""
    n = int(seconds / PERIOD)
    rtts = np.empty(n)
    missed = 0
    cpu = np.empty((n, 2))
    start = time.perf_counter()
    for i in range(n):
        slot = start + i * PERIOD
        while time.perf_counter() < slot:  # spin the last part: sleep() is too coarse for 1 ms
            remaining = slot - time.perf_counter()
            if remaining > 3e-4:
                time.sleep(remaining - 2e-4)
        c0, h0 = time.process_time(), time.thread_time()
        t0 = time.perf_counter()
        fn()
        t1 = time.perf_counter()
        cpu[i] = time.process_time() - c0, time.thread_time() - h0
        rtts[i] = t1 - t0
        if t1 > slot + PERIOD:
            missed += 1
    return rtts, missed, cpu


def summary(rtts: np.ndarray, missed: int, cpu: np.ndarray) -> dict:
    ms = rtts * 1e3
    return {"queries": int(len(ms)), "p50_ms": float(np.median(ms)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "mean_ms": float(ms.mean()), "missed_deadlines": int(missed),
            # medians: robust to the other processes of a shared machine (cache, frequency)
            "client_cpu_us_per_query": float(np.median(cpu[:, 0])) * 1e6,
            "client_thread_cpu_us_per_query": float(np.median(cpu[:, 1])) * 1e6}


def interleaved(cases: dict, seconds: float, block: float = 1.0) -> dict:
    """Run the cases in alternating blocks of `block` s, `seconds` each in all, so that load from
    elsewhere on a shared machine falls on all of them alike."""
    rtts = {name: [] for name in cases}
    missed = dict.fromkeys(cases, 0)
    cpu = {name: [] for name in cases}
    for _ in range(max(1, int(round(seconds / block)))):
        for name, fn in cases.items():
            r, m, c = paced(fn, block)
            rtts[name].append(r)
            missed[name] += m
            cpu[name].append(c)
    return {name: summary(np.concatenate(rtts[name]), missed[name], np.concatenate(cpu[name]))
            for name in cases}


def cpu_shares(pids: dict, seconds: float | None = None, since: dict | None = None) -> dict:
    """{service: share of one core}: over a window of `seconds` from now, or since `since`
    ({service: (cpu s, time)})."""
    if since is None:
        since = {name: (cpu_seconds(pid), time.monotonic()) for name, pid in pids.items()}
        time.sleep(seconds)
    return {name: (cpu_seconds(pid) - since[name][0]) / (time.monotonic() - since[name][1])
            for name, pid in pids.items()}


def wait_echo(session, payload: bytes) -> None:
    deadline = time.monotonic() + 30
    while True:
        replies = list(session.get(ECHO_KEY, payload=payload, timeout=1.0))
        if replies and replies[0].ok is not None:
            return
        if time.monotonic() > deadline:
            raise RuntimeError("echo server not answering")
        time.sleep(0.1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--skill", default="geodesic")
    parser.add_argument("--warmup", type=float, default=1.0)
    parser.add_argument("--stack", action="store_true",
                        help="also query the skill server of `rsds up` (every service, idle)")
    parser.add_argument("--realtime-priority", type=int, default=0, metavar="N",
                        help="run this process and the services under SCHED_FIFO at N (needs root)")
    args = parser.parse_args(argv)
    applied = realtime(args.realtime_priority)
    with (rsds_up() if args.stack else contextlib.nullcontext((None, {}))) as (stack_env, pids):
        results = _run(args, stack_env, pids)
    results["skill"] = args.skill
    results["realtime_priority"] = args.realtime_priority if applied else 0
    results["seconds_each"] = args.seconds
    results["period_ms"] = PERIOD * 1e3
    print(json.dumps(results, indent=2))
    return 0


def _run(args, stack_env: dict | None, pids: dict) -> dict:
    x = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])
    with private_stack([sys.executable, str(REPO / "bench" / "echo_server.py"), ECHO_KEY]), \
            SkillClient(timeout=1.0) as client, _stack_client(stack_env) as stack:
        client.wait_for(timeout=300)  # a loaded machine takes minutes to start services
        session = client.session
        payload = x.tobytes()
        wait_echo(session, payload)
        key = client.keys.velocity(args.skill)

        def echo():
            for reply in session.get(ECHO_KEY, payload=payload, timeout=1.0):
                assert reply.ok is not None

        def velocity_session_get():  # the client's query path before it declared queriers
            msg = client._transport.request(key, encode_with_array({}, "x", x[None, :]))
            decode_array(msg["xdot"], "xdot").copy()

        cases = {"echo": echo, "skill_velocity": lambda: client.velocity(args.skill, x),
                 "skill_velocity_session_get": velocity_session_get}
        out = {}
        if stack is not None:
            stack.wait_for("skill_server", "sim", "trainer", timeout=300)
            stack.velocity(args.skill, x)
            out["stack_idle_cpu_share"] = cpu_shares(pids, IDLE_WINDOW)
            cases["stack_velocity"] = lambda: stack.velocity(args.skill, x)
        for fn in cases.values():
            paced(fn, args.warmup)
        since = {name: (cpu_seconds(pid), time.monotonic()) for name, pid in pids.items()}
        out.update(interleaved(cases, args.seconds))
        if stack is not None:
            out["stack_cpu_share_during_run"] = cpu_shares(pids, since=since)
    echo_p50 = out["echo"]["p50_ms"]
    out["p50_ratio_velocity_over_echo"] = out["skill_velocity"]["p50_ms"] / echo_p50
    if stack is not None:
        out["p50_ratio_stack_over_alone"] = (out["stack_velocity"]["p50_ms"]
                                             / out["skill_velocity"]["p50_ms"])
        out["p50_ratio_stack_over_echo"] = out["stack_velocity"]["p50_ms"] / echo_p50
    return out


def _stack_client(env: dict | None):
    if env is None:
        return contextlib.nullcontext()
    return SkillClient(config=env[ENV_CONFIG], prefix=env[ENV_PREFIX], timeout=1.0)


if __name__ == "__main__":
    raise SystemExit(main())
