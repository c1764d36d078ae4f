"""``make bench``: every benchmark in turn, one JSON object per line, keyed by benchmark.

    .venv/bin/python bench/run_all.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RT = ["--realtime-priority", "20"]  # the SCHED_FIFO priority of the *_rt runs

BENCHES = {
    "inference": ["bench_inference.py"],
    "zenoh_rtt_geodesic": ["bench_zenoh_rtt.py", "--skill", "geodesic"],
    "zenoh_rtt_grasp": ["bench_zenoh_rtt.py", "--skill", "grasp"],
    # Zenoh's pools against one worker, and the CPU latency held (that case needs root)
    "zenoh_runtime": ["bench_zenoh_runtime.py"],
    "sim_loop": ["bench_sim_loop.py"],
    "lockstep_zenoh_grasp": ["bench_lockstep_zenoh.py", "--skill", "grasp"],
    "lockstep_zenoh_geodesic": ["bench_lockstep_zenoh.py", "--skill", "geodesic"],
    # lock-step executions through the simulator service, by pipeline depth
    "service_lockstep_grasp": ["bench_lockstep_service.py", "--skill", "grasp"],
    # the same under SCHED_FIFO (client and services; needs root or CAP_SYS_NICE, else it
    # reports realtime_priority 0 and measures normal scheduling)
    "zenoh_rtt_geodesic_rt": ["bench_zenoh_rtt.py", "--skill", "geodesic", *RT],
    "zenoh_rtt_grasp_rt": ["bench_zenoh_rtt.py", "--skill", "grasp", *RT],
    "lockstep_zenoh_grasp_rt": ["bench_lockstep_zenoh.py", "--skill", "grasp", *RT],
    "lockstep_zenoh_geodesic_rt": ["bench_lockstep_zenoh.py", "--skill", "geodesic", *RT],
    "training": ["bench_training.py"],
    "dashboard_render": ["bench_dashboard_render.py"],  # needs Debian's chromium (make browser)
}
QUICK = {**{k: ["--seconds", "2"] for k in BENCHES if k.startswith("zenoh_rtt")},
         "zenoh_runtime": ["--seconds", "1", "--rounds", "1"],
         **{k: ["--ticks", "1000", "--repeats", "1"] for k in BENCHES if k.startswith("lockstep")},
         "service_lockstep_grasp": ["--rounds", "1", "--runs", "1", "--depths", "2"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="shorter runs (a smoke test of the benchmarks)")
    parser.add_argument("--only", nargs="*", choices=sorted(BENCHES), help="a subset")
    args = parser.parse_args(argv)
    failed = 0
    for name in args.only or BENCHES:
        script, *rest = BENCHES[name]
        if not (HERE / script).exists():
            continue
        quick = QUICK.get(name, []) if args.quick else []
        cmd = [sys.executable, str(HERE / script), *rest, *quick]
        out = subprocess.run(cmd, capture_output=True, text=True)
        try:
            start = out.stdout.index("{")
            result = json.loads(out.stdout[start:])
        except ValueError:
            result = {"error": (out.stderr or out.stdout)[-2000:], "returncode": out.returncode}
            failed += 1
        print(json.dumps({name: result}), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
