"""The torch path on SPD(2) beside S^2: velocity and velocity + backward of an untrained RSDS.

    .venv/bin/python bench/bench_spd.py [--states 300] [--reps 3]

Both models have the library's default flow (3 x 32 tanh, 4 charts x 8 Euler steps) and are
timed on the same number of states (SPD: uniform in the geodesic ball of radius 1.5 around I;
S^2: uniform), one torch thread, best of ``--reps``.  ``block_matrix_exp`` times SPD(2) again
with the general-n formulas (torch.linalg.matrix_exp of block matrices) instead of the 2 x 2
closed forms, the cost before them.  Prints one JSON document; the machine's load beside.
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

from models import RSDS  # noqa: E402 -- after the path set-up above
from models.manifolds import SPD, Sphere, _expm  # noqa: E402


def _time(model, x, reps: int) -> dict:
    model.velocity(x[:4])
    fwd = bwd = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        with torch.no_grad():
            model.velocity(x)
        fwd = min(fwd, time.perf_counter() - t)
        t = time.perf_counter()
        model.velocity(x).pow(2).sum().backward()
        bwd = min(bwd, time.perf_counter() - t)
    return {"velocity_s": round(fwd, 4), "velocity_and_backward_s": round(bwd, 4)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--states", type=int, default=300)
    p.add_argument("--reps", type=int, default=3)
    args = p.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    spd, s2 = SPD(2), Sphere(2)
    eye = torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    x_spd = spd.random_uniform(args.states, generator=g, center=eye, radius=1.5)
    x_s2 = s2.random_uniform(args.states, generator=g)
    out = {"states": args.states, "load_average": os.getloadavg(),
           "S2": _time(RSDS(s2, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)), x_s2,
                       args.reps),
           "SPD2_closed_form": _time(RSDS(spd, eye), x_spd, args.reps)}
    # the general-n formulas for n = 2, in place of the closed forms
    saved = _expm.expm, _expm.dexpm, _expm.d2expm
    import models.manifolds.spd as spd_module

    spd_module.expm = torch.linalg.matrix_exp
    spd_module.dexpm = _expm.dexpm_block
    spd_module.d2expm = _expm.d2expm_block
    try:
        out["SPD2_block_matrix_exp"] = _time(RSDS(spd, eye), x_spd, args.reps)
    finally:
        spd_module.expm, spd_module.dexpm, spd_module.d2expm = saved
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
