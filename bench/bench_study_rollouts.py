"""The study's rollouts on the compiled path beside the torch path (issue 14: the study's time).

    .venv/bin/python bench/bench_study_rollouts.py [--starts 200] [--steps 40] [--reps 2]

Times ``--steps`` Exp-Euler steps from ``--starts`` uniform starts on S^3 (the success rate's
rollouts: 1000 starts, ~650 steps in the study) for an untrained RSDS and EuclideanFlow with
the library's default flow (3 x 32 tanh, 4 charts x 8 Euler steps; training changes the
weights, not the cost), by ``models.evaluate.rollout`` (torch) and ``skills.metrics.rollout``
(compiled where supported), one thread each, best of ``--reps``, alternating.  Prints one JSON
document: seconds, the ratio, the largest difference between the two paths' end states, the
cost per state-step, and the load average beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import RSDS, EuclideanFlow  # noqa: E402 -- after the path set-up above
from models.evaluate import rollout as torch_rollout  # noqa: E402
from models.manifolds import Sphere  # noqa: E402
from skills.metrics import rollout as study_rollout  # noqa: E402


def _best(fn, reps: int):
    best, out = float("inf"), None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--starts", type=int, default=200)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--reps", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)
    s3 = Sphere(3)
    goal = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    x0 = s3.random_uniform(args.starts, generator=torch.Generator().manual_seed(0))
    out = {"starts": args.starts, "steps": args.steps, "load_average_before": os.getloadavg()}
    for name, model in (("rsds", RSDS(s3, goal, seed=0)),
                        ("euclidean_flow", EuclideanFlow(s3, goal, seed=0))):
        study_rollout(model, x0[:2], 0.03, 1)  # compile or load the kernel
        t_fast, fast = _best(lambda m=model: study_rollout(m, x0, 0.03, args.steps,
                                                          keep_path=False), args.reps)
        t_torch, ref = _best(lambda m=model: torch_rollout(m, x0, 0.03, args.steps)[-1],
                             args.reps)
        per = args.starts * args.steps
        out[name] = {"torch_s": round(t_torch, 3), "compiled_s": round(t_fast, 3),
                     "speedup": round(t_torch / t_fast, 1),
                     "max_end_state_difference": float((fast - ref).abs().max()),
                     "compiled_us_per_state_step": round(1e6 * t_fast / per, 2),
                     "torch_us_per_state_step": round(1e6 * t_torch / per, 2)}
    out["load_average_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
