"""Soak: repeated executions with goal shifts and pushes against one simulator and one skill
server (real processes on a private port) for a set time; every execution must succeed, and no
process may grow in resident memory, open files or threads.

Each execution goes to a seeded random goal in front of the robot; part way it gets a goal
shift of up to 6 cm and a push of 10-25 N for 0.2 s on the hand (the order and the moments
vary); every 10th execution starts with a reset to the home posture. After each execution the
resident size (VmRSS), open file descriptors and threads of the skill server, the simulator
and this client are sampled. Growth is measured from the end of the warm-up (a tenth of the
time, at least one minute) to the end, and as the peak after warm-up. Prints JSON.

    nice -n 10 .venv/bin/python bench/bench_soak.py [--minutes 30] [--skill geodesic] [--seed 0]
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
from _stack import REPO, stop

from protocol.config import ENV_CONFIG, ENV_PREFIX
from services.launcher import private_env

HAND_DOWN = (1.0, 0.0, 0.0, 0.0)
# Goals: a box in front of the robot, well inside sim/goal.py's Workspace.
GOAL_LOW, GOAL_HIGH = np.array([0.35, -0.25, 0.20]), np.array([0.60, 0.25, 0.50])
SHIFT_MAX = 0.06  # m
EXECUTION_TIMEOUT = 30.0  # s of execution before the simulator aborts it
RESET_EVERY = 10


def sample(pid: int) -> dict:
    """Resident KiB, open descriptors and threads of a process."""
    status = dict(line.split(":", 1) for line in
                  Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return {"rss_kib": int(status["VmRSS"].split()[0]), "threads": int(status["Threads"]),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def one_execution(client, rng: np.random.Generator, skill: str, index: int) -> dict:
    from clients import InvalidRequest, Pose

    if index % RESET_EVERY == 0:
        client.reset()
    goal = rng.uniform(GOAL_LOW, GOAL_HIGH)
    t0 = time.monotonic()
    run = client.execute(skill, Pose(tuple(goal), HAND_DOWN), timeout=EXECUTION_TIMEOUT)
    events = [("shift", rng.uniform(0.2, 0.8)), ("push", rng.uniform(0.2, 1.2))]
    done = []
    for what, at in sorted(events, key=lambda e: e[1]):
        time.sleep(max(0.0, t0 + at - time.monotonic()))
        if run.done:
            break
        if what == "shift":
            shifted = np.clip(goal + rng.uniform(-SHIFT_MAX, SHIFT_MAX, 3), GOAL_LOW, GOAL_HIGH)
            try:
                run.shift_goal(Pose(tuple(shifted), HAND_DOWN))
            except InvalidRequest as exc:  # ended between the check and the shift: refused
                if "has ended" not in str(exc):
                    raise
                break
        else:
            direction = rng.normal(size=3)
            force = direction / np.linalg.norm(direction) * rng.uniform(10.0, 25.0)
            client.perturb(force.tolist(), duration=0.2)
        done.append(what)
    result = run.result(timeout=EXECUTION_TIMEOUT + 30)
    return {"status": result.status, "reason": result.reason,
            "position_error": result.position_error, "duration": result.duration,
            "wall_s": time.monotonic() - t0, "shifted": "shift" in done, "pushed": "push" in done}


def growth(series: list[dict], start: int) -> dict:
    """From sample ``start`` (the end of warm-up) to the last, per figure: the value at start,
    at the end, the peak after start, and the growth in percent (end and peak)."""
    out = {}
    for figure in ("rss_kib", "fds", "threads"):
        values = [s[figure] for s in series[start:]]
        base = values[0]
        out[figure] = {"after_warmup": base, "end": values[-1], "peak": max(values),
                       "end_growth_pct": 100.0 * (values[-1] - base) / base,
                       "peak_growth_pct": 100.0 * (max(values) - base) / base}
    return out


def soak(client, procs: dict, args) -> dict:
    rng = np.random.default_rng(args.seed)
    start = time.monotonic()
    warmup_until = start + max(60.0, args.minutes * 6.0)
    end = start + args.minutes * 60.0
    series = {name: [] for name in (*procs, "client")}
    results, warmup_index = [], None
    while time.monotonic() < end:
        results.append(one_execution(client, rng, args.skill, len(results)))
        for name, pid in {**procs, "client": os.getpid()}.items():
            series[name].append(sample(pid))
        if warmup_index is None and time.monotonic() >= warmup_until:
            warmup_index = len(results) - 1
    failures = [dict(r, index=i) for i, r in enumerate(results) if r["status"] != "succeeded"]
    errors = np.array([r["position_error"] for r in results])
    wall = np.array([r["wall_s"] for r in results])
    return {"executions": len(results), "succeeded": len(results) - len(failures),
            "failures": failures[:20], "warmup_executions": warmup_index,
            "with_shift": sum(r["shifted"] for r in results),
            "with_push": sum(r["pushed"] for r in results),
            "position_error_mm": {"median": 1e3 * float(np.median(errors)),
                                  "max": 1e3 * float(errors.max())},
            "wall_s_per_execution": {"median": float(np.median(wall)), "max": float(wall.max())},
            "growth_after_warmup": {name: growth(s, warmup_index or 0)
                                    for name, s in series.items()},
            "first_sample": {name: s[0] for name, s in series.items()},
            "rss_mib_every_50": {name: [round(x["rss_kib"] / 1024, 1) for x in s[::50]]
                                 for name, s in series.items()}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--skill", default="geodesic")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="rsds-soak-"))
    env = private_env(folder, prefix="soak", log_level="WARNING")
    env["PYTHONPATH"] = str(REPO)
    os.environ.update({k: env[k] for k in (ENV_CONFIG, ENV_PREFIX)})
    load = os.getloadavg()
    procs = {name: subprocess.Popen([sys.executable, "-m", "apps.cli", "serve", command], env=env,
                                    stdout=open(folder / f"{command}.log", "wb"),
                                    stderr=subprocess.STDOUT)
             for name, command in (("skill_server", "skill-server"), ("sim", "sim"))}
    from clients import SkillClient

    try:
        with SkillClient(timeout=10.0) as client:
            client.wait_for("skill_server", "sim", timeout=180)
            out = soak(client, {n: p.pid for n, p in procs.items()}, args)
        out.update(minutes=args.minutes, skill=args.skill, seed=args.seed, logs=str(folder),
                   load_average_before=load, load_average_after=os.getloadavg(),
                   alive_after={n: p.poll() is None for n, p in procs.items()})
        print(json.dumps(out, indent=1))
    finally:
        stop(procs.values(), 20.0)
    return 0 if out["succeeded"] == out["executions"] else 1


if __name__ == "__main__":
    sys.exit(main())
