"""A shipped pose skill against itself retrained with today's `train`, in model space.

    .venv/bin/python bench/bench_pose_retrain.py --skill draw [--far-weight 0.3] [--epochs 800]

Retrains the skill on its shipped recordings (skills/shipped/<skill>_demos.npz, preprocessed
as the shipped skill was; nine train, the tenth is held out) with make_shipped's settings and
the library's current defaults, then compares the shipped model, the retrained one and the
geodesic skill *without the simulator*: Exp-Euler rollouts of the field itself (dt 0.01 s,
30 s), so it runs in minutes where bench_teach_targets.py needs the robot. Prints JSON:

  fidelity       DTW (skills.metrics.dtwd) from the held-out start to the held-out
                 demonstration, position (m) and orientation (rad), and its ratio to the
                 geodesic skill's (issue 12's fidelity target: at most 1/3)
  away           from 50 starts within 15 cm of the training demonstrations' starts: path
                 length / straight-line distance to the goal, median and worst (target < 2)

A proxy for bench_teach_targets.py's figures (the robot's tracking and the random starts'
orientations are left out), to choose what to retrain before running that benchmark.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from bench_teach_targets import SHIPPED, shipped_demos

import models
from models.manifolds import Euclidean, Sphere, pose_manifold
from services.skill_server.registry import geodesic_pose_model
from skills.metrics import dtwd, reproduce

DT, STEPS, N_AWAY, AWAY_M = 0.01, 3000, 50, 0.15


def away(model, demos, goal: torch.Tensor, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    starts = torch.stack([torch.as_tensor(demos[i % (len(demos) - 1)][0][0]).clone()
                          for i in range(N_AWAY)])
    for s in starts:
        d = rng.normal(size=3)
        s[:3] += torch.as_tensor(d * AWAY_M * rng.uniform() ** (1 / 3) / np.linalg.norm(d))
    ratios = []
    for p in reproduce(model, starts, DT, [STEPS] * N_AWAY):
        length = (p[1:, :3] - p[:-1, :3]).norm(dim=-1).sum().item()
        ratios.append(length / max((p[0, :3] - goal[:3]).norm().item(), 1e-9))
    return {"path_ratio_median": float(np.median(ratios)), "path_ratio_worst": max(ratios)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--skill", default="draw", choices=["grasp", "draw"])
    parser.add_argument("--epochs", type=int, default=800)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--far-weight", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    shipped = models.load_model(SHIPPED / f"{args.skill}.rsds")
    goal = shipped.attractor
    demos = shipped_demos(args.skill, goal.numpy())
    t0 = time.perf_counter()
    retrained = models.train(demos[:-1], pose_manifold(), epochs=args.epochs, lr=args.lr,
                             lr_decay_epoch=int(args.epochs * 2 / 3), seed=args.seed,
                             far_weight=args.far_weight, validation=demos[-1:], progress=False)
    out = {"skill": args.skill, "epochs": args.epochs, "far_weight": args.far_weight,
           "train_s": time.perf_counter() - t0, "flow_scale": retrained.hyper["flow_scale"]}
    geodesic = geodesic_pose_model(goal)
    held = torch.as_tensor(demos[-1][0])
    for name, model in (("shipped", shipped), ("retrained", retrained), ("geodesic", geodesic)):
        path = reproduce(model, held[:1], DT, [STEPS])[0]
        out[name] = {"dtw_position_m": dtwd(Euclidean(3), held[:, :3], path[:, :3]),
                     "dtw_orientation_rad": dtwd(Sphere(3), held[:, 3:], path[:, 3:])}
        if name != "geodesic":
            out[name].update(away(model, demos, goal, args.seed))
    for name in ("shipped", "retrained"):
        for part in ("position_m", "orientation_rad"):
            out[name][f"ratio_{part}"] = (out[name][f"dtw_{part}"]
                                          / out["geodesic"][f"dtw_{part}"])
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
