"""Load: N client processes, each sending velocity queries at R per second for S seconds to one
skill server, every reply checked against a direct computation of the same field.

Starts a skill server on a private port, then N worker processes (this file with --worker),
each with its own SkillClient, paced to R queries per second with random pose states (seeded
per worker). Afterwards each worker recomputes every state with the built-in geodesic model in
process (services/skill_server/registry.py builtin_skills) and counts mismatches. Prints JSON:
per worker and overall, queries, errors, mismatches, round-trip p50/p99/max (ms), the rate
achieved; and the machine's load average before the run.

    .venv/bin/python bench/bench_load.py [--clients 8] [--rate 500] [--seconds 60]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
from _stack import REPO, private_stack

MATCH_ATOL = 1e-9  # m/s, rad/s: the server computes the same float64 field


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """n poses within 0.3 m of the workspace centre, random unit quaternions (x, y, z, w)."""
    p = np.array([0.5, 0.0, 0.4]) + rng.uniform(-0.3, 0.3, (n, 3))
    q = rng.normal(size=(n, 4))
    return np.hstack([p, q / np.linalg.norm(q, axis=1, keepdims=True)])


def worker(index: int, rate: float, seconds: float) -> dict:
    from clients import SkillClient

    rng = np.random.default_rng(1000 + index)
    n = int(rate * seconds)
    states, period = random_states(rng, n), 1.0 / rate
    replies, rtts, errors = np.full((n, 7), np.nan), np.full(n, np.nan), 0
    with SkillClient(timeout=1.0) as client:
        client.wait_for(timeout=120)
        start = time.perf_counter()
        for i in range(n):
            slot = start + i * period
            now = time.perf_counter()
            if slot > now:
                time.sleep(slot - now)
            t0 = time.perf_counter()
            try:
                replies[i] = client.velocity("geodesic", states[i])
                rtts[i] = time.perf_counter() - t0
            except Exception:  # counted; the run goes on
                errors += 1
        elapsed = time.perf_counter() - start
    return {"worker": index, "queries": n, "errors": errors, "elapsed_s": elapsed,
            "mismatches": _mismatches(states, replies), **_latency(rtts)}


def _mismatches(states: np.ndarray, replies: np.ndarray) -> int:
    import torch

    from services.skill_server.registry import builtin_skills

    model = builtin_skills()["geodesic"]
    with torch.no_grad():
        expected = model.velocity(torch.as_tensor(states)).numpy()
    ok = ~np.isnan(replies).any(axis=1)
    return int((np.abs(replies[ok] - expected[ok]).max(axis=1) > MATCH_ATOL).sum())


def _latency(rtts: np.ndarray) -> dict:
    done = rtts[~np.isnan(rtts)] * 1e3
    if done.size == 0:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None}
    return {"p50_ms": float(np.percentile(done, 50)), "p99_ms": float(np.percentile(done, 99)),
            "max_ms": float(done.max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--rate", type=float, default=500.0, help="queries per second each")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.rate, args.seconds)))
        return 0
    load = os.getloadavg()
    with private_stack() as env:
        env = dict(env, PYTHONPATH=str(REPO))
        procs = [subprocess.Popen([sys.executable, __file__, "--worker", str(i), "--rate",
                                   str(args.rate), "--seconds", str(args.seconds)],
                                  env=env, stdout=subprocess.PIPE, text=True)
                 for i in range(args.clients)]
        results = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    total = sum(r["queries"] for r in results)
    print(json.dumps({
        "clients": args.clients, "rate_each": args.rate, "seconds": args.seconds,
        "load_average_before": load, "cpus": os.cpu_count(),
        "queries": total, "errors": sum(r["errors"] for r in results),
        "mismatches": sum(r["mismatches"] for r in results),
        "p99_ms_worst_client": max(r["p99_ms"] or float("inf") for r in results),
        "achieved_rate_total": total / max(r["elapsed_s"] for r in results),
        "workers": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
