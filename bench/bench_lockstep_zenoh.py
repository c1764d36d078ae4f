"""Lock-step simulator loop with a skill-server query over Zenoh every 1 ms tick.

Real-time factor (simulated seconds / wall seconds) of 1 kHz physics + impedance control +
Ruckig + one velocity query per tick, where the query goes to a real skill server process over
Zenoh (`RemoteVelocitySource`, as the simulator service does), plain and pipelined (the query
travels while the physics steps; `ExecutorOptions.pipeline`, with one query in flight and with
`pipeline_depth` 2 and 3), beside the same loop with the velocity computed in-process
(`FunctionSource` over the skill server's own hot path, `HostedSkill.served_velocity`: the
compiled check, the kernel into reused buffers), in the same run; also the loop's own CPU per
tick (this process, every thread) and the skill server's (its process, from /proc): on two
cores their sum bounds the real-time factor. Prints JSON.

    .venv/bin/python bench/bench_lockstep_zenoh.py [--ticks 3000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from _stack import cpu_seconds, private_stack, realtime

from clients import SkillClient
from services.sim.remote_source import RemoteVelocitySource
from services.skill_server.registry import SkillRegistry, builtin_skills
from services.skill_server.server import SHIPPED
from sim import Clock, Executor, ExecutorOptions, FunctionSource, Robot, Simulation

GOAL = np.array([0.45, 0.2, 0.35, 1.0, 0.0, 0.0, 0.0])


def run_ticks(robot: Robot, source, attractor, ticks: int, depth: int = 0,
              server_pid: int | None = None) -> tuple[float, float, float]:
    """(wall seconds, CPU seconds of this process, of the server process ``server_pid``) for
    `ticks` lock-step ticks of one execution (restarted if it converges); ``depth`` queries in
    flight (0: no pipeline)."""
    options = ExecutorOptions(clock=Clock.LOCKSTEP, timeout_s=1e3, record=False,
                              pipeline=depth > 0, pipeline_depth=max(depth, 1))
    robot.reset()
    executor = Executor(robot, source, GOAL, attractor, options=options)
    server = (lambda: cpu_seconds(server_pid)) if server_pid else (lambda: 0.0)
    t0, c0, s0 = time.perf_counter(), time.process_time(), server()
    for _ in range(ticks):
        if executor.step().terminal:
            robot.reset()
            executor = Executor(robot, source, GOAL, attractor, options=options)
    return time.perf_counter() - t0, time.process_time() - c0, server() - s0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skill", default="geodesic",
                        help="geodesic or a shipped skill (e.g. grasp)")
    parser.add_argument("--realtime-priority", type=int, default=0, metavar="N",
                        help="run this process and the services under SCHED_FIFO at N (needs root)")
    args = parser.parse_args(argv)
    applied = realtime(args.realtime_priority)
    registry = SkillRegistry()
    for name, model in builtin_skills().items():
        registry.offer(name, model, 1, "builtin")
    registry.load_dir(SHIPPED)
    local = registry.get(args.skill)  # the same hosted skill, in this process
    pids: list[int] = []
    with private_stack(pids=pids), SkillClient(timeout=2.0) as client, Simulation() as world:
        client.wait_for(timeout=120)
        robot = Robot(world)
        remote = RemoteVelocitySource(client.session, client.keys, args.skill, timeout=1.0)
        inproc = FunctionSource(lambda x: local.served_velocity(
            np.ascontiguousarray(x, dtype=np.float64)).reshape(-1).copy())
        run_ticks(robot, remote, local.attractor, 300)  # warm up both paths
        run_ticks(robot, inproc, local.attractor, 300)
        out = {"skill": args.skill, "repeats": args.repeats,
               "realtime_priority": args.realtime_priority if applied else 0}
        cases = {"zenoh_skill_server": (remote, 0), "zenoh_skill_server_pipelined": (remote, 1),
                 "zenoh_skill_server_pipelined_depth2": (remote, 2),
                 "zenoh_skill_server_pipelined_depth3": (remote, 3), "in_process": (inproc, 0)}
        runs = {name: [] for name in cases}
        for _ in range(args.repeats):  # interleaved, so that outside load falls on all alike
            for name, (source, depth) in cases.items():
                runs[name].append(run_ticks(robot, source, local.attractor, args.ticks, depth,
                                            pids[0]))
        for name in cases:
            wall, cpu, server_cpu = np.median(np.array(runs[name]), axis=0)
            out[name] = {"ticks": args.ticks, "median_wall_s": float(wall),
                         "us_per_tick": float(wall / args.ticks * 1e6),
                         "loop_cpu_us_per_tick": float(cpu / args.ticks * 1e6),
                         # /proc counts in clock ticks (10 ms): over 2,000 ticks, +-5 us a tick
                         "server_cpu_us_per_tick": float(server_cpu / args.ticks * 1e6),
                         "real_time_factor": float(args.ticks * world.time_step / wall)}
        remote.close()
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
