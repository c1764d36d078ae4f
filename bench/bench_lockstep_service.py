"""Lock-step executions through the simulator service, as a user runs them: real-time factor by
pipeline depth.

Where bench_lockstep_zenoh.py times the simulator's loop in this process, this starts the real
services on a private port (a skill server, and `rsds serve sim --clock lockstep
--pipeline-depth k` for each depth in turn) and executes a skill from the client, from the home
posture to a goal; each execution's real-time factor is its simulated duration over its wall
time as the simulator measured them (`Result.duration / Result.wall_time`), beside the CPU
that the simulator and the skill server processes spent over it, per simulated millisecond
(on two cores their sum bounds the factor: 4x needs at most 500 us). Depths alternate
over ``--rounds`` (a fresh simulator each time), so outside load falls on all alike. Prints
JSON: per depth, every execution's factor and their median.

    .venv/bin/python bench/bench_lockstep_service.py [--skill grasp] [--depths 1 2 3]
                                                     [--rounds 2] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
from _stack import cpu_seconds, private_stack

from clients import Pose, SkillClient
from sim import MAX_PIPELINE_DEPTH

GOALS = [Pose((0.45, 0.2, 0.35), (1.0, 0.0, 0.0, 0.0)),
         Pose((0.5, -0.15, 0.3), (1.0, 0.0, 0.0, 0.0))]


def run_depth(skill: str, depth: int, runs: int) -> list[dict]:
    sim = [sys.executable, "-m", "apps.cli", "serve", "sim", "--clock", "lockstep",
           "--pipeline-depth", str(depth)]
    out, pids = [], []
    with private_stack(sim, pids=pids), SkillClient(timeout=10.0) as client:
        client.wait_for("skill_server", "sim", timeout=120)
        server_pid, sim_pid = pids
        for i in range(runs + 1):  # the first warms both processes up and is not counted
            client.reset()
            c_sim, c_server = cpu_seconds(sim_pid), cpu_seconds(server_pid)
            result = client.execute(skill, GOALS[i % len(GOALS)], timeout=30.0).result(60)
            if not result.succeeded:
                raise RuntimeError(f"depth {depth}: execution {result.status}: {result.reason}")
            if i:
                ms = result.duration * 1e3  # /proc counts in 10 ms ticks: about +-5 us here
                out.append({"duration_s": result.duration, "wall_s": result.wall_time,
                            "real_time_factor": result.duration / result.wall_time,
                            "sim_cpu_us_per_ms": (cpu_seconds(sim_pid) - c_sim) / ms * 1e6,
                            "server_cpu_us_per_ms":
                                (cpu_seconds(server_pid) - c_server) / ms * 1e6})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--skill", default="grasp")
    p.add_argument("--depths", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--runs", type=int, default=3, help="executions per depth and round")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.runs < 1 or not all(1 <= d <= MAX_PIPELINE_DEPTH
                                                   for d in args.depths):
        p.error(f"--rounds and --runs at least 1, --depths in [1, {MAX_PIPELINE_DEPTH}]")
    load = [round(v, 2) for v in os.getloadavg()]
    runs: dict[int, list[dict]] = {d: [] for d in args.depths}
    for _ in range(args.rounds):
        for depth in args.depths:
            runs[depth] += run_depth(args.skill, depth, args.runs)
    out = {"benchmark": "lockstep-service", "skill": args.skill, "load_average_start": load,
           "load_average_end": [round(v, 2) for v in os.getloadavg()],
           "depths": {str(d): {**{f"median_{k}": round(float(np.median([r[k] for r in rs])), 2)
                               for k in ("real_time_factor", "sim_cpu_us_per_ms",
                                         "server_cpu_us_per_ms")}, "executions": rs}
                      for d, rs in runs.items()}}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
