"""Lock-step simulator loop with a skill-server query over Zenoh every 1 ms tick.

Real-time factor (simulated seconds / wall seconds) of 1 kHz physics + impedance control +
Ruckig + one velocity query per tick, where the query goes to a real skill server process over
Zenoh (`RemoteVelocitySource`, as the simulator service does), beside the same loop with the
velocity computed in-process (`FunctionSource`), in the same run. Prints JSON.

    .venv/bin/python bench/bench_lockstep_zenoh.py [--ticks 3000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.bench_zenoh_rtt import free_port  # noqa: E402
from clients import SkillClient  # noqa: E402
from services.protocol.config import write_config  # noqa: E402
from services.sim.remote_source import RemoteVelocitySource  # noqa: E402
from services.skill_server.registry import BUILTIN_ATTRACTOR, builtin_skills  # noqa: E402
from sim import Clock, Executor, ExecutorOptions, FunctionSource, Robot, Simulation  # noqa: E402

GOAL = np.array([0.45, 0.2, 0.35, 1.0, 0.0, 0.0, 0.0])


def run_ticks(robot: Robot, source, ticks: int) -> float:
    """Wall seconds for `ticks` lock-step ticks of one execution (restarted if it converges)."""
    options = ExecutorOptions(clock=Clock.LOCKSTEP, timeout_s=1e3, record=False)
    robot.reset()
    executor = Executor(robot, source, GOAL, BUILTIN_ATTRACTOR, options=options)
    t0 = time.perf_counter()
    for _ in range(ticks):
        if executor.step().terminal:
            robot.reset()
            executor = Executor(robot, source, GOAL, BUILTIN_ATTRACTOR, options=options)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="rsds-bench-"))
    conf = write_config(tmp / "zenoh.json5", free_port())
    env = dict(os.environ, RSDS_ZENOH_CONFIG=str(conf), RSDS_PREFIX="bench", PYTHONPATH=str(REPO),
               RSDS_MODELS=str(tmp / "models"), RSDS_LOG_LEVEL="WARNING")
    os.environ.update(RSDS_ZENOH_CONFIG=str(conf), RSDS_PREFIX="bench")
    server = subprocess.Popen([sys.executable, "-m", "services.cli", "serve", "skill-server"], env=env)
    hosted = builtin_skills()["geodesic"]
    from services.skill_server.registry import HostedSkill

    local = HostedSkill.of("geodesic", hosted, 1, "builtin")
    try:
        with SkillClient(timeout=2.0) as client, Simulation() as world:
            client.wait_for(timeout=120)
            robot = Robot(world)
            remote = RemoteVelocitySource(client.session, client.keys, "geodesic", timeout=1.0)
            inproc = FunctionSource(lambda x: local.velocity(local.check_states(x)).reshape(-1))
            run_ticks(robot, remote, 300)  # warm up both paths
            run_ticks(robot, inproc, 300)
            out = {}
            for name, source in (("zenoh_skill_server", remote), ("in_process", inproc)):
                walls = [run_ticks(robot, source, args.ticks) for _ in range(args.repeats)]
                wall = float(np.median(walls))
                out[name] = {"ticks": args.ticks, "median_wall_s": wall,
                             "us_per_tick": wall / args.ticks * 1e6,
                             "real_time_factor": args.ticks * world.time_step / wall}
        out["repeats"] = args.repeats
        print(json.dumps(out, indent=2))
    finally:
        server.terminate()
        server.wait(10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
