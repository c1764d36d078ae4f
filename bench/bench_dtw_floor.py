"""How close a benchmark's held-out demonstration is to the training ones, beside the geodesic
field's DTWD: the floor under the studies' DTWD target (issues 14 and 15: RSDS <= 1/5 of the
geodesic field's).

    .venv/bin/python bench/bench_dtw_floor.py [--benchmarks lasa rlasa-uq rlasa-spd]
                                              [--shapes ...|all]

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
from skills.benchmarks import BENCHMARKS, benchmark  # noqa: E402
from skills.evaluate import REPRO_DT, geodesic_reference  # noqa: E402
from skills.lasa import PAPER_SHAPES  # noqa: E402
from skills.study import DEFAULT_RADIUS  # noqa: E402 -- the study's LASA radius (R-LASA ignores it)


def floor(bench_name: str, shape: str, subsample: int) -> dict:
    skill = benchmark(bench_name).load(shape, subsample=subsample, radius=DEFAULT_RADIUS)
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
    p.add_argument("--benchmarks", nargs="+", default=list(BENCHMARKS), choices=list(BENCHMARKS))
    p.add_argument("--shapes", nargs="+", default=list(PAPER_SHAPES),
                   help="shape names, or 'all' for every shape of each benchmark")
    p.add_argument("--subsample", type=int, default=20)
    args = p.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", RuntimeWarning)  # SPD's rollouts on the torch path
    out = {}
    for name in args.benchmarks:
        shapes = benchmark(name).shapes() if args.shapes == ["all"] else args.shapes
        out[name] = {s: floor(name, s, args.subsample) for s in shapes}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
