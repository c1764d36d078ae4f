"""Which score picks the candidate that reproduces the held-out demonstration best, read from a
plain study of several groups of K seeds: for each saved model, the score ``train`` picks its
candidates by (``reproduction_dtwd``: rollouts from the training demonstrations' starts) and an
alternative, ``between``: rollouts from the geodesic midpoints of every pair of training starts,
each scored by its DTWD to the nearer of the two demonstrations (new starts among the
demonstrated ones, as a held-out start is); then, per rule, the mean held-out DTWD of the
model it keeps from each group of K seeds (seeds 0..K-1, K..2K-1, ...).

    .venv/bin/python bench/bench_candidate_scores.py --study DIR --benchmark rlasa-uq [--k 3]

DIR: the output folder of ``rsds eval ... --seeds N`` (N a multiple of K; the study's settings,
without ``candidates``).  Prints one JSON document: the per-model scores and the summary.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import models  # noqa: E402 -- after the path set-up above
from models.reproduction import demo_duration, dtwd, reproduction_dtwd, rollout  # noqa: E402
from skills.benchmarks import BENCHMARKS, benchmark  # noqa: E402
from skills.study import DEFAULT_RADIUS  # noqa: E402 -- the study's LASA radius

RULES = {"reproduction (train's)": lambda r: r["reproduction"],
         "between": lambda r: r["between"],
         "reproduction + between": lambda r: r["reproduction"] + r["between"]}


def between_dtwd(model, demos, points: int = 200) -> float:
    """The mean over pairs of training demonstrations of the DTWD between the rollout from the
    midpoint of their starts and the nearer of the two."""
    m = model.manifold
    durations = [demo_duration(m, x, v) for x, v in demos]
    pairs = list(itertools.combinations(range(len(demos)), 2))
    starts = torch.stack([m.expmap(a, 0.5 * m.logmap(a, b)) for a, b in (
        (demos[i][0][0].to(model.dtype), demos[j][0][0].to(model.dtype)) for i, j in pairs)])
    dt = max(durations) / points
    paths = rollout(model, starts, dt, points)
    return float(np.mean([min(dtwd(m, demos[k][0].to(model.dtype),
                                   paths[: max(1, round(durations[k] / dt)) + 1, p])
                              for k in pair) for p, pair in enumerate(pairs)]))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--study", required=True, type=Path)
    p.add_argument("--benchmark", required=True, choices=sorted(BENCHMARKS))
    p.add_argument("--k", type=int, default=3, help="candidates a group")
    p.add_argument("--subsample", type=int, default=20, help="the study's --subsample")
    a = p.parse_args()
    warnings.simplefilter("ignore")
    with open(a.study / "results.csv", newline="") as fh:
        rows = {(r["shape"], int(r["seed"]), r["method"]): r for r in csv.DictReader(fh)}
    bench = benchmark(a.benchmark)
    scored, demos_of = [], {}
    for (shape, seed, method), row in sorted(rows.items()):
        path = a.study / "models" / f"{shape}_{method}_s{seed}.rsds"
        if method == "geodesic" or not path.exists():
            continue
        if shape not in demos_of:  # one load a shape, shared by its methods and seeds
            demos_of[shape] = bench.load(shape, subsample=a.subsample,
                                         radius=DEFAULT_RADIUS).train_demos
        demos = demos_of[shape]
        model = models.load_model(path)
        scored.append({"shape": shape, "method": method, "seed": seed,
                       "reproduction": reproduction_dtwd(model, demos),
                       "between": between_dtwd(model, demos), "heldout": float(row["dtwd"])})
    summary = {}
    for method in sorted({r["method"] for r in scored}):
        picks: dict[str, list[float]] = {"mean of the seeds": [], "best (held-out known)": []}
        for shape in sorted({r["shape"] for r in scored}):
            mine = sorted((r for r in scored if r["method"] == method and r["shape"] == shape),
                          key=lambda r: r["seed"])
            for g in range(0, len(mine) - a.k + 1, a.k):
                group = mine[g:g + a.k]
                picks["mean of the seeds"].append(np.mean([r["heldout"] for r in group]))
                picks["best (held-out known)"].append(min(r["heldout"] for r in group))
                for name, rule in RULES.items():
                    picks.setdefault(name, []).append(min(group, key=rule)["heldout"])
        summary[method] = {name: round(float(np.mean(v)), 4) for name, v in picks.items()}
        summary[method]["groups"] = len(picks["mean of the seeds"])
    print(json.dumps({"study": str(a.study), "k": a.k, "summary": summary, "models": scored},
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
