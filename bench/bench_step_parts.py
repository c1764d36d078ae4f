"""Where a chart step of the fast path spends its time, alone and in groups of states; JSON.

    .venv/bin/python bench/bench_step_parts.py [--calls 2000] [--rounds 15]

For RSDS on S^2 (width 32) and R^3 x S^3 (width 16) with trained-scale weights (as in
``bench_inference.py``), a numba loop repeats one piece of a chart step (``_field_kernels``)
for a whole group of states, ``--calls`` times, and reports the median over ``--rounds`` of
the time per state and step: the whole chart-field evaluation (``chart_fields``), the MLP with
its Jacobian (``mlp_jvp``), Exp with its frame, the output projection, the chart velocity, and
the Euler sum; for a group of one and for the default group size.  Also one hidden layer's
product alone (``dense``, width x width over the group's lanes) against the multiply-adds the
core could do in that time (``bench_inference.peak_gflops``: two FMA pipes at the clock in
/proc/cpuinfo, which is the nominal one: above 1 where the core runs faster, as boost does).
The pieces see the group's work arrays as ``velocity_batch`` carves them, with w a small
tangent step so that every branch is the one of a step inside a chart.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench_inference import CASES, peak_gflops, trained_looking  # noqa: E402

from models import RSDS  # noqa: E402
from models.fast import FastField  # noqa: E402
from models.fast._field_kernels import _axpy, chart_fields  # noqa: E402
from models.fast._layout_kernels import carve, unpack  # noqa: E402
from models.fast._manifold_kernels import (  # noqa: E402
    chart_velocity_jvp_inplace,
    expmap_jvp,
    output_tangent_jvp_inplace,
    tangent_basis,
)
from models.fast._mlp_kernels import dense, mlp_jvp  # noqa: E402

PARTS = ("chart_field", "mlp", "exp", "projection", "chart_velocity", "euler_sum", "dense_layer")


@njit(cache=False)
def _run(fp, ip, work, xs, calls, part):
    psi, _, _ = unpack(fp, ip)
    lay, fdim, net = psi[0], psi[1], psi[3]
    ftype, fstart, fsize = lay
    gw, ex, _, _, _, _, _, _, _ = carve(work, ip)
    za3, cache, blk, flat, mw = gw
    g, m = ex.shape[0], za3.shape[1]
    for q in range(g):
        blk[q, 0, 0, :] = xs[q]
        tangent_basis(ftype, fstart, fsize, fdim, xs[q], ex[q])
        blk[q, 0, 1:, :] = ex[q]
        blk[q, 1, 0, :] = 0.05 * ex[q][0]
        blk[q, 1, 1:, :] = 0.01 * ex[q]
    w_hid = net[2]
    acc = 0.0
    for _ in range(calls):
        if part == 0:
            chart_fields(lay, net, g, 0.3, 1, False, gw)
        elif part == 1:
            mlp_jvp(net, 0.3, g, m - 1, mw)
        elif part == 2:
            for q in range(g):
                expmap_jvp(ftype, fstart, fsize, blk[q, 0, 0], blk[q, 1, 0], blk[q, 0, 1:],
                           blk[q, 1, 1:], za3[q, 0], za3[q, 1:], cache[q])
        elif part == 3:
            for q in range(g):
                output_tangent_jvp_inplace(ftype, fstart, fsize, za3[q, 0], blk[q, 2, 0],
                                           za3[q, 1:], blk[q, 2, 1:])
        elif part == 4:
            for q in range(g):
                chart_velocity_jvp_inplace(ftype, fstart, fsize, blk[q, 0, 0], blk[q, 1, 0],
                                           blk[q, 2, 0], blk[q, 0, 1:], blk[q, 1, 1:],
                                           blk[q, 2, 1:], cache[q])
        elif part == 5:
            for q in range(g):
                _axpy(flat[q, 4], flat[q, 4], 1e-9, flat[q, 2])
        else:
            dense(w_hid[0], w_hid.shape[1], mw[1], g * m, mw[2])
        acc += blk[0, 2, 0, 0] + mw[2][0, 0]
    return acc


def _time(field, x, calls: int, rounds: int) -> dict:
    work = np.zeros(field._work_size)
    out = {}
    for k, part in enumerate(PARTS):
        _run(field._fp, field._ip, work, x, 10, k)
        ts = []
        for _ in range(rounds):
            t = time.perf_counter()
            _run(field._fp, field._ip, work, x, calls, k)
            ts.append((time.perf_counter() - t) / calls)
        per = 1 if part == "dense_layer" else field.group  # the layer: per call, all lanes
        out[part] = round(float(np.median(ts)) / per * 1e9, 1)
    return out


def main(calls: int, rounds: int) -> dict:
    torch.set_num_threads(1)
    peak = peak_gflops()
    result = {"benchmark": "chart_step_parts", "unit": "ns per state and step "
              "(dense_layer: ns per call over the group's lanes)", "machine": peak,
              "loadavg_start": [round(v, 2) for v in os.getloadavg()]}
    for name, (manifold, attractor, width) in CASES.items():
        model = trained_looking(RSDS(manifold, attractor, {"width": width}, seed=1), seed=2)
        gen = torch.Generator().manual_seed(3)
        x = manifold.random_uniform(64, generator=gen, center=model.attractor).numpy()
        row = {}
        for group in (1, FastField(model).group):
            field = FastField(model, group=group)
            parts = _time(field, x, calls, rounds)
            lanes = group * (1 + int(manifold.dim))
            # the layer's multiply-adds against the core's (half its FLOPs a cycle) in that time
            fmas = width * width * lanes
            cycles = parts["dense_layer"] * peak["ghz"]
            parts["dense_fraction_of_nominal_peak"] = round(
                fmas / (cycles * peak["dp_flops_per_cycle"] / 2), 3) \
                if math.isfinite(cycles) else None
            row[f"group_{group}"] = {"lanes": lanes, **parts}
        result[name] = row
    result["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    return result


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=15)
    a = p.parse_args()
    if a.calls < 1 or a.rounds < 1:
        p.error("--calls and --rounds must be at least 1")
    print(json.dumps(main(a.calls, a.rounds), indent=2))
