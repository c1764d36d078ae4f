"""The client of a host in a network namespace: a process the tests run with
``ip netns exec``, since a test's own process lives in the host's namespace. Prints one JSON
line per result (and ``started`` once an execution is accepted).

    python tests/network/drive.py wait SERVICE ...
    python tests/network/drive.py execute X Y Z [--timeout S]
    python tests/network/drive.py train NAME
    python tests/network/drive.py replicas N     (until N skill servers are alive)
    python tests/network/drive.py gone SERVICE   (until no SERVICE is alive: its session closed)
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from clients import Pose, SkillClient
from sim.reference import Limits

# a small job: what is tested is where the model goes, not how good it is
TRAIN = dict(epochs=3, samples_per_demo=8, n_starts=4, min_success_rate=0.0, hidden_layers=1,
             n_charts=2, steps_per_chart=4)
LIMIT_RTOL = 1e-6
MOVING = 0.01  # m from the goal: farther than this the field's target twist is never zero


def limits_check(records: dict) -> dict:
    """Peaks of the commanded twist, its mean acceleration between records and its jerk,
    against the executor's limits (a mean over an interval is bounded by the limit too)."""
    limits, twist, t = Limits(), records["twist"], records["time"].reshape(-1)
    accel = np.diff(twist, axis=0) / np.diff(t)[:, None]
    peaks = {
        "linear_velocity": np.linalg.norm(twist[:, :3], axis=1).max(),
        "angular_velocity": np.linalg.norm(twist[:, 3:], axis=1).max(),
        "linear_acceleration": np.linalg.norm(accel[:, :3], axis=1).max(),
        "angular_acceleration": np.linalg.norm(accel[:, 3:], axis=1).max(),
        "linear_jerk": np.linalg.norm(records["jerk"][:, :3], axis=1).max(),
        "angular_jerk": np.linalg.norm(records["jerk"][:, 3:], axis=1).max(),
    }
    over = [k for k, v in peaks.items() if v > getattr(limits, k) * (1 + LIMIT_RTOL)]
    return {"peaks": {k: float(v) for k, v in peaks.items()}, "over_limits": over,
            "final_speed": float(np.linalg.norm(twist[-1]))}


def longest_stale(records: dict, goal) -> float:
    """The longest run (s) of records with a zero target twist while the robot is farther than
    MOVING from the goal: no fresh answer for the stale budget (50 ms) shows so."""
    t = records["time"].reshape(-1)
    moving = np.linalg.norm(records["measured"][:, :3] - np.asarray(goal), axis=1) > MOVING
    stale = moving & (np.linalg.norm(records["target"], axis=1) == 0.0)
    best = run = 0
    for flag in stale:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best * float(np.median(np.diff(t))) if len(t) > 1 else 0.0


def execute(client: SkillClient, goal, timeout: float) -> dict:
    run = client.execute("geodesic", Pose(tuple(goal), Pose.HAND_DOWN), timeout=timeout)
    print("started", flush=True)
    result = run.result(timeout=timeout + 30, records=True)
    return {"status": result.status, "reason": result.reason,
            "position_error": result.position_error, "duration": result.duration,
            "longest_stale_s": longest_stale(result.records, goal),
            **limits_check(result.records)}


def train(client: SkillClient, name: str) -> dict:
    from skills.lasa import load_shape

    demos = [(x.numpy(), v.numpy()) for x, v in load_shape("Angle", subsample=50).demos]
    version = client.train(name, demos, manifold="S2", **TRAIN).result(timeout=240)
    start = demos[0][0][0]  # a state on the skill's manifold
    deadline = time.monotonic() + 30
    served, error = None, ""
    while True:  # the model travels to the skill server's host: wait for it there
        try:
            served = client.velocity_with_version(name, start).model_version
        except Exception as exc:  # not hosted yet (SkillNotFound) or a late reply
            error = f"{type(exc).__name__}: {exc}"
        if served == version or time.monotonic() > deadline:
            return {"version": version, "served_version": served, "last_error": error}
        time.sleep(0.2)


def replicas(client: SkillClient, count: int, timeout: float = 120) -> dict:
    """Wait until ``count`` skill servers are alive and each answers a velocity query (no
    consolidation: one reply from each); their numbers."""
    import zenoh

    from protocol import encode_with_array

    deadline = time.monotonic() + timeout
    payload = encode_with_array({}, "x", np.array([[0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0]]))
    while True:
        alive = len(client.services().get("skill_server", []))
        answers = sum(r.ok is not None for r in client.session.get(
            client.keys.velocity("geodesic"), payload=payload, timeout=2.0,
            consolidation=zenoh.ConsolidationMode.NONE))
        if (alive == count and answers == count) or time.monotonic() > deadline:
            return {"alive": alive, "answers": answers}
        time.sleep(0.2)


def gone(client: SkillClient, service: str, timeout: float = 60) -> dict:
    """Wait until no ``service`` is alive (its liveliness token ended: its session, or a router
    between, closed); the seconds waited."""
    start = time.monotonic()
    while service in client.services(timeout=2.0) and time.monotonic() - start < timeout:
        time.sleep(0.1)
    return {"gone": service not in client.services(timeout=2.0),
            "after_s": time.monotonic() - start}


def main() -> int:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="cmd", required=True)
    sub.add_parser("wait").add_argument("services", nargs="+")
    p = sub.add_parser("execute")
    p.add_argument("goal", nargs=3, type=float)
    p.add_argument("--timeout", type=float, default=20.0)
    sub.add_parser("train").add_argument("name")
    sub.add_parser("replicas").add_argument("count", type=int)
    sub.add_parser("gone").add_argument("service")
    args = parser.parse_args()
    with SkillClient(timeout=10.0) as client:
        if args.cmd == "wait":
            for service in args.services:
                client.wait_for(service, timeout=120)
            out = {"alive": args.services}
        elif args.cmd == "replicas":
            out = replicas(client, args.count)
        elif args.cmd == "gone":
            out = gone(client, args.service)
        elif args.cmd == "execute":
            out = execute(client, args.goal, args.timeout)
        else:
            out = train(client, args.name)
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
