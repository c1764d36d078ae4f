"""Single-state latency of the fast path against a commit's, each kernel alone in its process; JSON.

    .venv/bin/python bench/bench_single_alone.py --baseline-rev REV [--calls 20000] [--pairs 3]

``bench_inference.py`` times the current kernel and a baseline call by call in one process,
where each kernel's code and data push the other's out of the caches between calls: a
difference there may be the two kernels' interference, not either one's speed. Here every
run is its own interpreter holding one kernel (the current ``models/fast`` or the copy from
``--baseline-rev``), which calls ``velocity`` on one state at a time, ``--calls`` times over a
pool of 200 states of RSDS on S^2 (width 32) and R^3 x S^3 (width 16), with trained-scale
weights as in ``bench_inference.py``. Runs alternate (current, baseline) ``--pairs`` times;
the report is each run's mean time a call, and the median over pairs of baseline / current.
The baseline's numba cache is compiled by its first run and loaded by the others.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(BENCH.parent))


def _run_one(baseline: str | None, case: str, calls: int) -> float:
    """In this process: mean seconds a single-state ``velocity`` call."""
    import numpy as np
    import torch
    from bench_inference import CASES, load_baseline, trained_looking

    from models import RSDS
    from models.fast import compile_field

    make = load_baseline(baseline) if baseline else compile_field
    manifold, attractor, width = CASES[case]
    model = trained_looking(RSDS(manifold, attractor, {"width": width}, seed=1), seed=2)
    pool = manifold.random_uniform(200, generator=torch.Generator().manual_seed(3),
                                   center=model.attractor).numpy()
    singles = [np.ascontiguousarray(pool[i:i + 1]) for i in range(len(pool))]
    field = make(model)
    for a in singles:  # warm-up (and, on a first run, the compile)
        field.velocity(a)
    t = time.perf_counter()
    for r in range(calls):
        field.velocity(singles[r % len(singles)])
    return (time.perf_counter() - t) / calls


def _spawn(baseline: str | None, case: str, calls: int) -> float:
    cmd = [sys.executable, __file__, "--child", case, "--calls", str(calls)]
    if baseline:
        cmd += ["--child-baseline", baseline]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    return float(out.strip().splitlines()[-1])


def main(rev: str, calls: int, pairs: int) -> dict:
    from bench_inference import CASES, baseline_from_rev

    result = {"benchmark": "single_state_alone", "baseline_rev": rev, "calls": calls,
              "loadavg_start": [round(v, 2) for v in os.getloadavg()]}
    with tempfile.TemporaryDirectory(prefix="rsds-baseline-") as tmp:
        base = baseline_from_rev(rev, Path(tmp) / "fast")
        for case in CASES:
            cur, old = [], []
            for _ in range(pairs):
                cur.append(_spawn(None, case, calls))
                old.append(_spawn(base, case, calls))
            ratios = sorted(b / c for b, c in zip(old, cur, strict=True))
            result[case] = {"current_us": [round(c * 1e6, 2) for c in cur],
                            "baseline_us": [round(b * 1e6, 2) for b in old],
                            "baseline_over_current_median": round(ratios[len(ratios) // 2], 3)}
    result["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    return result


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline-rev", help="the git revision whose models/fast to compare")
    p.add_argument("--calls", type=int, default=20_000)
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--child-baseline", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.calls < 1 or a.pairs < 1:
        p.error("--calls and --pairs must be at least 1")
    if a.child:
        print(_run_one(a.child_baseline, a.child, a.calls))
    elif not a.baseline_rev:
        p.error("--baseline-rev is required")
    else:
        print(json.dumps(main(a.baseline_rev, a.calls, a.pairs), indent=2))
