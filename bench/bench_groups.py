"""Groups of states in the fast path's batches: each group size against a group of one; JSON.

    .venv/bin/python bench/bench_groups.py [--states 1000] [--rounds 25]

``FastField(model, group=k)`` runs k states of a batch through psi in lock step, their MLP
evaluations in one pass (``models/fast/_layout_kernels.group_size`` picks the default). Every
size gives the same velocities bit for bit, so only the time differs. For RSDS on S^2 (width
32), R^3 x S^3 (width 16) and SPD(2) (width 32), trained-scale weights as in
``bench_inference.py``, this times one batch of ``--states`` uniform states with each size in
turn, ``--rounds`` times, one thread, and reports per size the median of the ratios
t(group 1) / t(group k) taken within a round (this host's speed swings by 1.5x within
minutes: ratios of neighbouring calls are what compares), and the median states/s.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench_inference import CASES, trained_looking  # noqa: E402 (the path set above)

from models import RSDS  # noqa: E402
from models.fast import FastField  # noqa: E402
from models.manifolds import SPD  # noqa: E402

# up to about 170 lanes: the default is about 42 with AVX2 and 168 with AVX-512
SIZES = {"S2_w32": (1, 2, 4, 6, 9, 14, 21, 28, 37, 56), "R3xS3_w16": (1, 2, 4, 6, 9, 12, 16, 24),
         "SPD2_w32": (1, 3, 5, 10, 16, 21, 28, 42)}


def sweep(model, x: np.ndarray, sizes, rounds: int) -> dict:
    fields = {k: FastField(model, group=k) for k in sizes}
    want = fields[1].velocity(x)
    for k, f in fields.items():
        if not np.array_equal(f.velocity(x), want):  # the premise of the comparison
            raise AssertionError(f"group {k} changed the velocities")
    times: dict[int, list[float]] = {k: [] for k in sizes}
    for _ in range(rounds):
        for k, f in fields.items():
            t = time.thread_time()
            f.velocity(x)
            times[k].append(time.thread_time() - t)
    base = np.asarray(times[1])
    return {"default_group": FastField(model).group,
            "speedup_over_group_1": {k: round(float(np.median(base / np.asarray(v))), 3)
                                     for k, v in times.items()},
            "states_per_s_cpu": {k: round(x.shape[0] / float(np.median(v)))
                                 for k, v in times.items()}}


def main(states: int, rounds: int) -> dict:
    torch.set_num_threads(1)
    cases = dict(CASES)
    cases["SPD2_w32"] = (SPD(2), [1.0, 0.2, 0.2, 0.8], 32)
    out = {"benchmark": "fast_path_groups", "states": states, "rounds": rounds,
           "loadavg_start": [round(v, 2) for v in os.getloadavg()]}
    for name, (manifold, attractor, width) in cases.items():
        model = trained_looking(RSDS(manifold, attractor, {"width": width}, seed=1), seed=2)
        gen = torch.Generator().manual_seed(3)
        x = manifold.random_uniform(states, generator=gen, center=model.attractor).numpy()
        out[name] = sweep(model, x, SIZES[name], rounds)
    out["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--states", type=int, default=1000)
    p.add_argument("--rounds", type=int, default=25)
    a = p.parse_args()
    if a.states < 1 or a.rounds < 1:
        p.error("--states and --rounds must be at least 1")
    print(json.dumps(main(a.states, a.rounds), indent=2))
