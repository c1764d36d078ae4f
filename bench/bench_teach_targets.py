"""The targets of the taught skills (issue 12, docs/results.md); prints one JSON object.

    .venv/bin/python bench/bench_teach_targets.py [--skills grasp draw] [--random 50]
                                                  [--models DIR]

In process (no services): the shipped model (or ``DIR/<skill>.rsds``, a retrained candidate
on the shipped recordings), compiled (models/fast), drives the simulated
Panda through `sim.Executor` (lock-step, a query every 1 ms tick, the default tolerances of
1 cm and 2 deg). Every start pose is reached from home by hand guiding (teach mode, then
impedance holds it). For each skill:

  demo_starts     from the ten demonstrations' starts (their recorded first poses)
  random_starts   from N starts within 15 cm and 30 deg of a demonstration's start
  goal_shifts     from the demonstration starts toward goals moved up to 20 cm and 45 deg
  pushes          from the demonstration starts, a 30 N push of 0.2 s at 1 s
  fidelity        DTW (skills/metrics.py dtwd, 100 points) between the executed path from the
                  held-out demonstration's start and that demonstration, R^3 (m) and S^3
                  (rad) apart, beside the built-in geodesic skill started at the same pose
  away            from the random starts: path length / straight-line distance, and the
                  highest point above the start and the goal (m)
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np
import torch

import models
import sim
from models.fast.field import compile_field
from models.manifolds import Euclidean, Sphere, pose_manifold
from services.skill_server.registry import geodesic_pose_model
from services.trainer.demofile import load_demos
from sim import quaternion as quat
from skills.metrics import dtwd
from skills.preprocess import preprocess

SHIPPED = Path(__file__).resolve().parent.parent / "skills" / "shipped"
HELD_OUT = 9  # make_shipped trains on demonstrations 0-8


def place(robot: sim.Robot, pose: np.ndarray) -> np.ndarray:
    """From home, guide the hand to `pose` in teach mode and hold it there; the pose reached.
    (From home every time, so a run that ended in an odd posture does not bear on the next.)"""
    robot.reset()
    mode = sim.TeachMode(robot)
    mode.guide(sim.path_through(np.array([robot.state.pose, pose]), 0.3, 1.2, settle_s=0.6))
    while mode.guide_remaining_s > 0 or mode.phase is sim.TeachPhase.ENTERING:
        mode.step()
    mode.leave()
    while robot.teach is not None:
        mode.step()
    for _ in range(100):
        robot.tick()
    return robot.state.pose


def execute(robot, field, attractor, goal, *, push=None) -> dict:
    source = sim.FunctionSource(lambda x: field.velocity(x[None])[0])
    ex = sim.Executor(robot, source, goal, attractor,
                      options=sim.ExecutorOptions(timeout_s=30.0))
    start = robot.state.pose
    while not ex.status.terminal:
        ex.step()
        if push is not None and ex.ticks == 1000:
            robot.sim.apply_wrench(push, duration_s=0.2)
    rec = ex.records()
    fb = ex.feedback()
    path = rec.measured[::10]
    lin, ang = ex.peak_jerk
    lim = robot.limits
    length = float(np.sum(np.linalg.norm(np.diff(path[:, :3], axis=0), axis=1)))
    straight = float(np.linalg.norm(goal[:3] - start[:3]))
    return {"ok": ex.status is sim.ExecutionStatus.SUCCEEDED, "mm": fb.position_error * 1e3,
            "deg": math.degrees(fb.orientation_error), "time_s": fb.time_s,
            "jerk_ok": lin <= lim.linear_jerk * 1.001 and ang <= lim.angular_jerk * 1.001,
            "path": path, "ratio": length / straight if straight > 0.01 else float("nan"),
            "height": float(path[:, 2].max() - max(start[2], goal[2]))}


def summary(runs: list[dict]) -> dict:
    return {"n": len(runs), "converged": sum(r["ok"] for r in runs),
            "within_jerk_limits": sum(r["jerk_ok"] for r in runs),
            "worst_mm": max(r["mm"] for r in runs), "worst_deg": max(r["deg"] for r in runs),
            "mean_time_s": float(np.mean([r["time_s"] for r in runs]))}


def perturbed(rng, pose: np.ndarray, max_m: float, max_rad: float) -> np.ndarray:
    """`pose` moved by a random translation (ball of max_m) and rotation (up to max_rad)."""
    d = rng.normal(size=3)
    d *= max_m * rng.uniform() ** (1 / 3) / np.linalg.norm(d)
    axis = rng.normal(size=3)
    rot = quat.from_rotation_vector(axis / np.linalg.norm(axis) * rng.uniform(0, max_rad))
    out = pose.copy()
    out[:3] += d
    out[3:] = quat.multiply(rot, pose[3:])
    return out


def reachable(pose: np.ndarray) -> bool:
    return sim.Workspace().explain(pose[:3]) is None and pose[2] > 0.1


def fidelity(robot, field, geodesic, attractor, demo: np.ndarray) -> dict:
    out = {}
    for name, f in (("learned", field), ("geodesic", geodesic)):
        place(robot, demo[0])
        path = torch.as_tensor(execute(robot, f, attractor, attractor)["path"])
        d = torch.as_tensor(demo)
        out[name] = {"dtw_position_m": dtwd(Euclidean(3), d[:, :3], path[:, :3]),
                     "dtw_orientation_rad": dtwd(Sphere(3), d[:, 3:], path[:, 3:])}
    out["ratio_position"] = out["learned"]["dtw_position_m"] / out["geodesic"]["dtw_position_m"]
    out["ratio_orientation"] = (out["learned"]["dtw_orientation_rad"]
                                / out["geodesic"]["dtw_orientation_rad"])
    return out


def shipped_demos(skill: str, attractor: np.ndarray) -> list:
    """The skill's shipped recordings, preprocessed toward ``attractor`` as make_shipped did:
    (poses, velocities) per demonstration, the held-out one last."""
    _, recordings = load_demos(SHIPPED / f"{skill}_demos.npz")
    return preprocess([(t, x) for x, t in recordings], pose_manifold().spec(), target=attractor)


def bench_skill(skill: str, n_random: int, seed: int, folder: Path = SHIPPED) -> dict:
    model = models.load_model(folder / f"{skill}.rsds")
    attractor = model.attractor.detach().numpy().astype(np.float64)
    field = compile_field(model)
    geodesic = compile_field(geodesic_pose_model(torch.as_tensor(attractor)))
    demos = [x for x, _ in shipped_demos(skill, attractor)]
    rng = np.random.default_rng(seed)
    out: dict = {}
    with sim.Simulation() as world:
        robot = sim.Robot(world)
        runs = {"demo_starts": [], "random_starts": [], "goal_shifts": [], "pushes": []}
        for d in demos:
            place(robot, d[0])
            runs["demo_starts"].append(execute(robot, field, attractor, attractor))
        while len(runs["random_starts"]) < n_random:
            start = perturbed(rng, demos[len(runs["random_starts"]) % len(demos)][0], 0.15,
                              math.radians(30))
            if reachable(start):
                place(robot, start)
                runs["random_starts"].append(execute(robot, field, attractor, attractor))
        for d in demos:
            goal = perturbed(rng, attractor, 0.2, math.radians(45))
            place(robot, d[0])
            runs["goal_shifts"].append(execute(robot, field, attractor, goal))
            place(robot, d[0])
            a = rng.uniform(0, 2 * math.pi)
            push = np.array([30 * math.cos(a), 30 * math.sin(a), 0.0])
            runs["pushes"].append(execute(robot, field, attractor, attractor, push=push))
        out = {k: summary(v) for k, v in runs.items()}
        rs = runs["random_starts"]
        out["away"] = {"worst_path_ratio": float(np.nanmax([r["ratio"] for r in rs])),
                       "median_path_ratio": float(np.nanmedian([r["ratio"] for r in rs])),
                       "highest_above_start_and_goal_m": max(r["height"] for r in rs)}
        out["fidelity_held_out"] = fidelity(robot, field, geodesic, attractor, demos[HELD_OUT])
    out["model"] = {"file": str(folder / f"{skill}.rsds"), "epochs": model.metadata.get("epochs"),
                    "far_weight": model.metadata.get("far_weight"),
                    "flow_scale": model.hyper.get("flow_scale")}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skills", nargs="+", default=["grasp", "draw"])
    parser.add_argument("--random", type=int, default=50, help="random starts per skill")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--models", type=Path, default=SHIPPED,
                        help="folder of the <skill>.rsds to measure (default: the shipped one)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    result = {"bench": "teach_targets", "machine": platform.processor() or platform.machine(),
              "skills": {s: bench_skill(s, args.random, args.seed, args.models)
                         for s in args.skills}}
    result["wall_s"] = time.time() - t0
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
