"""SPD(2) beside S^2: the torch path (velocity, velocity + backward) and the compiled fast path;
SPD(3)'s fast path (the general-n kernels) beside its torch path.

    .venv/bin/python bench/bench_spd.py [--states 300] [--reps 3] [--single-reps 2000]

Both models have the library's default flow (3 x 32 tanh, 4 charts x 8 Euler steps) and are
timed on the same number of states (SPD: uniform in the geodesic ball of radius 1.5 around I;
S^2: uniform), one torch thread, best of ``--reps``.  ``block_matrix_exp`` times SPD(2) again
with the general-n formulas (torch.linalg.matrix_exp of block matrices) instead of the 2 x 2
closed forms, the cost before them.  ``fast_path``: per manifold (SPD(2), S^2, SPD(3)),
``models.fast``'s ``velocity`` against ``model.velocity`` (torch.no_grad, one thread) side by
side on the same states, medians: one state a call (states cycled, ``--single-reps`` fast
calls, a tenth of that for torch) and the batch of ``--states`` (``--reps`` x 5 calls each),
with the largest difference between the two.  Prints one JSON document; the machine's load beside.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import RSDS  # noqa: E402 -- after the path set-up above
from models.fast import compile_field  # noqa: E402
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


def _median_s(fn, reps: int) -> float:
    times = []
    for i in range(reps):
        t = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _fast_vs_torch(model, x: torch.Tensor, single_reps: int, batch_reps: int) -> dict:
    """Median seconds of one-state and whole-batch calls, fast path beside model.velocity."""
    fast = compile_field(model)  # the kernel from numba's on-disk cache (or compiled here)
    xs = x.numpy()
    rows = [np.ascontiguousarray(xs[i:i + 1]) for i in range(xs.shape[0])]
    trows = [x[i:i + 1] for i in range(x.shape[0])]
    with torch.no_grad():
        ref = model.velocity(x).numpy()
        torch_one = _median_s(lambda i: model.velocity(trows[i % len(trows)]),
                              max(5, single_reps // 10))
        torch_batch = _median_s(lambda i: model.velocity(x), batch_reps)
    fast.velocity(rows[0])
    fast_one = _median_s(lambda i: fast.velocity(rows[i % len(rows)]), single_reps)
    fast_batch = _median_s(lambda i: fast.velocity(xs), batch_reps)
    return {"single_state_us": {"fast": round(fast_one * 1e6, 1),
                                "torch": round(torch_one * 1e6, 1),
                                "torch_over_fast": round(torch_one / fast_one, 1)},
            f"batch_{xs.shape[0]}_ms": {"fast": round(fast_batch * 1e3, 3),
                                        "torch": round(torch_batch * 1e3, 2),
                                        "torch_over_fast": round(torch_batch / fast_batch, 1)},
            "max_abs_difference": float(np.abs(fast.velocity(xs) - ref).max())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--states", type=int, default=300)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--single-reps", type=int, default=2000)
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
    spd3, eye3 = SPD(3), torch.eye(3, dtype=torch.float64).reshape(-1)
    x_spd3 = spd3.random_uniform(args.states, generator=g, center=eye3, radius=1.5)
    out["fast_path"] = {
        "SPD2": _fast_vs_torch(RSDS(spd, eye), x_spd, args.single_reps, 5 * args.reps),
        "S2": _fast_vs_torch(RSDS(s2, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)),
                             x_s2, args.single_reps, 5 * args.reps),
        "SPD3": _fast_vs_torch(RSDS(spd3, eye3), x_spd3, args.single_reps, 5 * args.reps)}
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
