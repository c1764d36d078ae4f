"""Real-time factor of the simulator loop at 1 kHz; prints one JSON object.

    .venv/bin/python bench/bench_sim_loop.py [--ticks 5000] [--repeats 3]

Cases (each the best of `repeats` runs of `ticks` ticks, so a busy shared machine shows less):
  physics            measure + one physics step, bias torques (no controller)
  physics_control    Robot.tick: Ruckig reference + impedance + physics
  lockstep_function  Executor, LOCKSTEP, a geodesic-skill query every tick (FunctionSource)
  lockstep_threaded  the same through a worker thread (ThreadedSource): the cost of a hand-over
real_time_factor = simulated seconds / wall seconds.
And the idle loop of the simulator service, paced at 1 kHz for --idle-seconds (the median of
`repeats`, interleaved): the CPU share of one core it costs this process
  idle_tick          Robot.tick() every period, as the service held before
  idle_hold          Robot.hold() every period: at rest only the clock steps (docs/sim.md)
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from sim import (
    Executor,
    ExecutorOptions,
    FunctionSource,
    Pacer,
    Robot,
    Simulation,
    ThreadedSource,
)
from sim import quaternion as quat

ATTRACTOR = np.concatenate(([0.1, -0.2, 0.3], quat.from_rotation_vector([0.4, -1.0, 2.0])))
GOAL = np.concatenate(([0.45, 0.15, 0.35],  # tool pointing down, tilted and turned
                       quat.multiply(quat.from_rotation_vector([0.35, 0.0, 0.8]),
                                     np.array([1.0, 0.0, 0.0, 0.0]))))


def geodesic(x: np.ndarray, speed: float = 0.25, radius: float = 0.05) -> np.ndarray:
    """The built-in geodesic skill toward ATTRACTOR on R^3 x S^3 (see tests/sim/conftest.py)."""
    q, y = x[3:], ATTRACTOR[3:]
    c = float(np.clip(q @ y, -1.0, 1.0))
    u = y - c * q
    n = float(np.linalg.norm(u))
    log_q = u * (np.arccos(c) / n) if n > 1e-12 else np.zeros(4)
    log = np.concatenate((ATTRACTOR[:3] - x[:3], log_q))
    d = float(np.linalg.norm(log))
    return log * (speed * np.tanh(d / radius) / d) if d > 1e-12 else np.zeros(7)


def timed(fn, ticks: int, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn(ticks)
        best = min(best, time.perf_counter() - t)
    return best


def idle_share(robot: Robot, step, seconds: float) -> float:
    """CPU share of one core of this process while `step()` runs paced at 1 kHz."""
    robot.reset()
    pacer = Pacer(robot.time_step)
    for _ in range(300):  # braked to rest first, as an idle simulator is
        step()
        pacer.wait()
    c, t = time.process_time(), time.perf_counter()
    for _ in range(int(seconds / robot.time_step)):
        step()
        pacer.wait()
    return (time.process_time() - c) / (time.perf_counter() - t)


def main(ticks: int, repeats: int, idle_seconds: float = 3.0) -> dict:
    results = {}
    with Simulation() as sim:
        robot = Robot(sim)
        dt = sim.time_step

        def physics(n):
            robot.reset()
            for _ in range(n):
                sim.step(sim.measure().bias_torques)

        def physics_control(n):
            robot.reset()
            twist = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.1])
            for k in range(n):
                robot.tick(twist if (k // 1000) % 2 == 0 else -twist)

        def executor(make_source):
            def run(n):
                done = 0
                while done < n:  # several executions if one converges early
                    robot.reset()
                    source = make_source()
                    ex = Executor(robot, source, GOAL, ATTRACTOR,
                                  options=ExecutorOptions(record=False))
                    while done < n and not ex.status.terminal:
                        ex.step()
                        done += 1
                    if hasattr(source, "close"):
                        source.close()
            return run

        cases = {
            "physics": physics,
            "physics_control": physics_control,
            "lockstep_function": executor(lambda: FunctionSource(geodesic)),
            "lockstep_threaded": executor(lambda: ThreadedSource(geodesic)),
        }
        for name, fn in cases.items():
            wall = timed(fn, ticks, repeats)
            results[name] = {"us_per_tick": round(wall / ticks * 1e6, 1),
                             "real_time_factor": round(ticks * dt / wall, 2)}
        idle = {"idle_tick": [], "idle_hold": []}
        for _ in range(repeats):
            idle["idle_tick"].append(idle_share(robot, robot.tick, idle_seconds))
            idle["idle_hold"].append(idle_share(robot, robot.hold, idle_seconds))
        for name, shares in idle.items():
            results[name] = {"cpu_share_of_a_core": round(float(np.median(shares)), 3)}
    return {"benchmark": "sim_loop", "time_step_s": dt, "ticks": ticks, "repeats": repeats,
            "python": platform.python_version(), "machine": platform.machine(),
            "results": results}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--idle-seconds", type=float, default=3.0)
    args = parser.parse_args()
    print(json.dumps(main(args.ticks, args.repeats, args.idle_seconds), indent=2))
