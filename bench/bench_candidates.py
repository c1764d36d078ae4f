"""What ``candidates`` = K buys, read from a study of K seeds: for each shape and trained
method, the seed that ``train(..., candidates=K)`` keeps, and its held-out DTWD beside the mean
over the seeds and the best of them.

    .venv/bin/python bench/bench_candidates.py --study DIR --benchmark {lasa,rlasa-uq,rlasa-spd}

DIR is the output folder of ``rsds eval ... --seeds K`` (first seed 0, the study's settings
without ``candidates``): its models of seeds 0 .. K-1 are exactly the candidates of study seed
0 with ``--set candidates=K`` (candidate seeds seed * K + i, and a candidate's training is the
plain training from its seed, bit for bit: tests/models/test_candidates.py).  So this scores
each saved model as ``train`` scores its candidates (``models.reproduction.reproduction_dtwd``
on the training demonstrations as the study passed them) and takes the smallest: the rows of
a K-candidate study's seed 0 without training anything.  Projected EuclideanFlow is the
projected EuclideanFlow model, so it gets EuclideanFlow's pick.  Prints one JSON document.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import models  # noqa: E402 -- after the path set-up above
from models.reproduction import reproduction_dtwd  # noqa: E402
from skills.benchmarks import BENCHMARKS, benchmark  # noqa: E402
from skills.study import DEFAULT_RADIUS  # noqa: E402 -- the study's LASA radius


def shape_picks(study: Path, bench, shape: str, rows: dict, k: int, subsample: int) -> dict:
    skill = bench.load(shape, subsample=subsample, radius=DEFAULT_RADIUS)
    out = {"shape": shape, "geodesic": float(rows[(shape, 0, "geodesic")]["dtwd"])}
    for method in ("rsds", "euclidean_flow"):
        scores = [reproduction_dtwd(models.load_model(
            study / "models" / f"{shape}_{method}_s{seed}.rsds"), skill.train_demos)
            for seed in range(k)]
        pick = int(np.argmin(scores))
        shared = [method] + (["projected_euclidean_flow"] if method == "euclidean_flow" else [])
        for name in shared:
            held = [float(rows[(shape, seed, name)]["dtwd"]) for seed in range(k)]
            out[name] = {"scores": scores, "pick": pick, "heldout": held, "picked": held[pick],
                         "mean": float(np.mean(held)), "best": min(held)}
    return out


def summary(picks: list[dict]) -> dict:
    out = {}
    for name in ("rsds", "euclidean_flow", "projected_euclidean_flow"):
        out[name] = {key: round(float(np.mean([p[name][key] for p in picks])), 5)
                     for key in ("picked", "mean", "best")}
        out[name]["shapes_at_most_a_fifth_of_geodesic"] = {
            key: int(sum(p[name][key] <= p["geodesic"] / 5 for p in picks))
            for key in ("picked", "mean")}
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--study", required=True, type=Path, help="a study folder of K seeds")
    p.add_argument("--benchmark", required=True, choices=sorted(BENCHMARKS))
    p.add_argument("--subsample", type=int, default=20, help="the study's --subsample")
    a = p.parse_args()
    warnings.simplefilter("ignore")
    with open(a.study / "results.csv", newline="") as fh:
        rows = {(r["shape"], int(r["seed"]), r["method"]): r for r in csv.DictReader(fh)}
    seeds = sorted({seed for _, seed, _ in rows})
    k = len(seeds)
    if seeds != list(range(k)):
        raise SystemExit(f"{a.study}: the seeds must be 0 .. K-1, got {seeds}")
    bench = benchmark(a.benchmark)
    shapes = sorted({shape for shape, _, _ in rows})
    picks = [shape_picks(a.study, bench, s, rows, k, a.subsample) for s in shapes]
    print(json.dumps({"study": str(a.study), "benchmark": a.benchmark, "candidates": k,
                      "summary": summary(picks), "shapes": picks}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
