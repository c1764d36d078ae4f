"""How close the R-LASA held-out demonstration is to the training ones, beside the geodesic
field's DTWD: the floor under the study's DTWD target (issue 14: RSDS <= 1/5 of the geodesic).

    .venv/bin/python bench/bench_rlasa_dtw_floor.py [--manifold uq spd] [--shapes ...]

Per shape, with the study's split and subsampling (``skills.benchmarks``, subsample 20):
DTWD (docs/metrics.md) of the held-out demonstration against each training demonstration
(min and mean), and against the geodesic field's reproduction from its start (the study's
``geodesic`` row).  A model that reproduced its nearest training demonstration exactly would
score about ``nearest``; so where ``nearest / geodesic`` > 0.2 the target asks for a
reproduction closer to the held-out demonstration than any demonstration it was trained on.
No training; prints one JSON document.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills import metrics  # noqa: E402 -- after the path set-up above
from skills.benchmarks import benchmark  # noqa: E402
from skills.evaluate import REPRO_DT, geodesic_reference  # noqa: E402
from skills.lasa import PAPER_SHAPES  # noqa: E402


def floor(bench_name: str, shape: str, subsample: int) -> dict:
    skill = benchmark(bench_name).load(shape, subsample=subsample, radius=None)
    m = skill.manifold
    test_x, _ = skill.test_demo
    d = [metrics.dtwd(m, test_x, x) for x, _ in skill.train_demos]
    steps = int(-(-float(skill.times[-1][-1] - skill.times[-1][0]) // REPRO_DT))
    repro = metrics.reproduce(geodesic_reference(skill), test_x[:1], REPRO_DT, [steps])[0]
    geo = metrics.dtwd(m, test_x, repro)
    return {"nearest_demo": round(min(d), 4), "mean_demo": round(sum(d) / len(d), 4),
            "geodesic": round(geo, 4), "nearest_over_geodesic": round(min(d) / geo, 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--manifold", nargs="+", default=["uq", "spd"], choices=["uq", "spd"])
    p.add_argument("--shapes", nargs="+", default=list(PAPER_SHAPES))
    p.add_argument("--subsample", type=int, default=20)
    args = p.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", RuntimeWarning)  # SPD's rollouts on the torch path
    out = {man: {s: floor(f"rlasa-{man}", s, args.subsample) for s in args.shapes}
           for man in args.manifold}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
