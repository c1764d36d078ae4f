"""Velocity-query compute: the fast path (models.fast) against the training path; one JSON.

    .venv/bin/python bench/bench_inference.py [--single-repeats 3000] [--torch-repeats 30]
                                              [--no-cold-compile] [--torch-threads 1]
                                              [--baseline DIR | --baseline-rev REV]

Models: RSDS on S^2 (width 32) and on R^3 x S^3 (width 16), the default chart method
(4 charts x 8 Euler steps, 3 hidden tanh layers, 20 RBF centres), weights of trained scale.
  single_state   one state per call, compute only (no transport): median and p90 of the wall
                 time per call, over states cycled from a pool; fast path vs
                 ``model.velocity`` under ``torch.no_grad`` with torch.set_num_threads(1).
  throughput     states per second for batches of N = 1, 100, 10,000 (median over repeats),
                 from the wall time and from the thread's CPU time (the machine is shared:
                 wall time includes time lost to other processes, CPU time does not).
  compile        numba kernel: load from the on-disk cache in this process, and (unless
                 --no-cold-compile) a cold compile in a subprocess with an empty cache dir.
  flops          the multiply-adds of the MLP and its Jacobian per query, counted from the
                 shapes (2 FLOPs each; the manifold steps, tanh and pullback not counted: a
                 lower bound), the FLOP/s this gives at the fast path's median, and the
                 machine's peak (cores x GHz x DP FLOPs per cycle from /proc/cpuinfo's flags).
  baseline       with --baseline DIR: DIR is another copy of the ``models/fast`` package,
                 timed in the same run and interleaved with the current one, call by call
                 and in both orders ("baseline_cpu_over_fast": the median of the adjacent
                 ratios of a batch's CPU time); --baseline-rev
                 REV makes that copy from a commit (``git show REV:models/fast/...`` into a
                 temporary directory, its ``from ..`` imports made absolute).
  velocity_into  the single-state figure without ``velocity``'s Python around the kernel
                 (caller-owned buffers, as the skill server calls it): the wrapper's share.
Both paths are single-threaded unless --torch-threads says otherwise for the training path;
at N = 10,000 the fast path is also timed with ``velocity(x, threads=2)`` ("fast_threads2",
wall time only: the work runs on pool threads).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from models import RSDS  # noqa: E402 (needs the path set above)
from models.fast import compile_field  # noqa: E402 (needs the path set above)
from models.manifolds import Sphere, pose_manifold  # noqa: E402 (needs the path set above)

CASES = {
    "S2_w32": (Sphere(2), [0.0, 0.6, 0.8], 32),
    "R3xS3_w16": (pose_manifold(), [0.3, -0.2, 0.5, 0.0, 0.0, 0.6, 0.8], 16),
}
BATCH_SIZES = (1, 100, 10_000)


def trained_looking(model: RSDS, seed: int) -> RSDS:
    """Weights of trained scale: MLP x 3 (so the spectral cap is active), RBF centres spread
    around the attractor, widths ~0.5, weights of either sign (as tests/models/test_fast.py)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in [*model.eta.weights, *model.eta.biases]:
            p.mul_(3.0)
        mag = model.magnitude
        k = mag.centers.shape[0]
        mag.centers.copy_(model.manifold.random_uniform(k, generator=gen, center=model.attractor,
                                                        radius=0.8))
        mag.log_sigma.copy_(math.log(0.5) + 0.3 * torch.randn(k, generator=gen,
                                                              dtype=torch.float64))
        mag.weights.copy_(1.5 * torch.randn(k, generator=gen, dtype=torch.float64))
    return model


def stats_us(seconds: list[float]) -> dict:
    a = np.asarray(seconds) * 1e6
    return {"median_us": round(float(np.median(a)), 2),
            "p90_us": round(float(np.percentile(a, 90)), 2),
            "min_us": round(float(a.min()), 2), "calls": len(a)}


def time_calls(fn, args_list: list, repeats: int) -> list[float]:
    out = []
    for r in range(repeats):
        a = args_list[r % len(args_list)]
        t = time.perf_counter()
        fn(a)
        out.append(time.perf_counter() - t)
    return out


def interleaved(fast, old, singles: list, repeats: int) -> tuple[dict, dict | None]:
    """Single-state timings of the current fast path and the baseline, call by call
    alternating, and which goes first alternating too (the second of a pair measured up to 6%
    faster here), so that both see the same machine load."""
    if old is None:
        return stats_us(time_calls(fast.velocity, singles, repeats)), None
    time_calls(old.velocity, singles, 200)  # warm-up
    tf, tb = [], []
    for r in range(repeats):
        pair = ((fast.velocity, tf), (old.velocity, tb))
        for fn, ts in pair if r % 2 == 0 else pair[::-1]:
            a = singles[r % len(singles)]
            t = time.perf_counter()
            fn(a)
            ts.append(time.perf_counter() - t)
    return stats_us(tf), stats_us(tb)


def throughput_pair(fast_fn, old_fn, x, repeats: int) -> tuple[dict, dict, float]:
    """``throughput`` of both, call by call alternating (repeats each, at least 7), and the
    median of the adjacent ratios of CPU time (old / fast): on a noisy host the medians of two
    separate runs can differ by more than the kernels do."""
    reps = max(7, repeats)
    cf, cb, wf, wb, ratios = [], [], [], [], []
    for r in range(reps):
        pair = ((fast_fn, cf, wf), (old_fn, cb, wb))
        for fn, cpus, walls in pair if r % 2 == 0 else pair[::-1]:
            c, t = time.thread_time(), time.perf_counter()
            fn(x)
            walls.append(time.perf_counter() - t)
            cpus.append(time.thread_time() - c)
        ratios.append(cb[-1] / max(cf[-1], 1e-9))
    n = x.shape[0]

    def summary(walls, cpus):
        return {"states_per_s_wall": round(n / float(np.median(walls)), 1), "repeats": reps,
                "states_per_s_cpu": round(n / max(float(np.median(cpus)), 1e-9), 1)}
    return summary(wf, cf), summary(wb, cb), round(float(np.median(ratios)), 3)


def throughput(fn, x, repeats: int, cpu: bool = True) -> dict:
    walls, cpus = [], []
    for _ in range(repeats):
        c, t = time.thread_time(), time.perf_counter()
        fn(x)
        walls.append(time.perf_counter() - t)
        cpus.append(time.thread_time() - c)
    n = x.shape[0]
    out = {"states_per_s_wall": round(n / float(np.median(walls)), 1), "repeats": repeats}
    if cpu:
        out["states_per_s_cpu"] = round(n / max(float(np.median(cpus)), 1e-9), 1)
    return out


def cold_compile_seconds() -> dict:
    """compile_field + first query in a fresh interpreter with an empty numba cache."""
    code = ("import time; t=time.perf_counter(); c=time.process_time()\n"
            "from models import RSDS; from models.manifolds import Sphere\n"
            "from models.fast import compile_field\n"
            "t1=time.perf_counter(); c1=time.process_time()\n"
            "f=compile_field(RSDS(Sphere(2),[0,0,1.],{'width':4}))\n"
            "import json; print(json.dumps({'wall_s': time.perf_counter()-t1,"
            " 'cpu_s': time.process_time()-c1}))")
    with tempfile.TemporaryDirectory(prefix="rsds-numba-") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp, PYTHONPATH=str(REPO))
        res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True, cwd=REPO)
    r = json.loads(res.stdout.strip().splitlines()[-1])
    return {k: round(v, 2) for k, v in r.items()}


def baseline_from_rev(rev: str, into: Path) -> str:
    """A copy of models/fast at commit ``rev`` in ``into`` (read-only git commands)."""
    names = subprocess.run(["git", "ls-tree", "--name-only", f"{rev}:models/fast"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split()
    into.mkdir(parents=True, exist_ok=True)
    for name in (n for n in names if n.endswith(".py")):
        src = subprocess.run(["git", "show", f"{rev}:models/fast/{name}"], cwd=REPO,
                             capture_output=True, text=True, check=True).stdout
        (into / name).write_text(src.replace("from ..", "from models."))
    return str(into)


def load_baseline(path: str | None):
    """The compile_field of a copy of the models/fast package at ``path`` (or None)."""
    if not path:
        return None
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "baseline_fast", Path(path) / "__init__.py", submodule_search_locations=[path])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["baseline_fast"] = mod
    spec.loader.exec_module(mod)
    return mod.compile_field


def peak_gflops() -> dict:
    """Cores x clock x double-precision FLOPs per cycle (2 FMA ports x lanes x 2)."""
    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    flags = next((ln.split(":")[1].split() for ln in info.splitlines()
                  if ln.startswith("flags")), [])
    mhz = next((float(ln.split(":")[1]) for ln in info.splitlines()
                if ln.startswith("cpu MHz")), float("nan"))
    per_cycle = 32 if "avx512f" in flags else 16 if "fma" in flags else 4
    name = next((ln.split(":")[1].strip() for ln in info.splitlines()
                 if ln.startswith("model name")), platform.processor())
    return {"cpu": name, "ghz": round(mhz / 1000, 3), "dp_flops_per_cycle": per_cycle,
            "peak_gflops_one_core": round(mhz / 1000 * per_cycle, 1)}


def mlp_flops(model) -> int:
    """FLOPs of the MLP and its Jacobian along the d-frame per query (module docstring)."""
    d = model.flow_manifold.dim
    ws = [w.shape for w in model.eta.weights]  # (out, in); the first has the t column
    macs = sum(o * (i - 1 if j == 0 else i) for j, (o, i) in enumerate(ws)) * (1 + d)
    hp = model.hyper
    evals = hp["n_charts"] * hp["steps_per_chart"] * (4 if hp["solver"] == "rk4" else 1)
    return 2 * macs * evals


def machine() -> dict:
    return {"cpus": os.cpu_count(), "loadavg_start": [round(v, 2) for v in os.getloadavg()],
            "python": platform.python_version(), "torch": torch.__version__,
            "numpy": np.__version__, "numba": __import__("numba").__version__,
            "torch_threads": torch.get_num_threads(), "fast_path_threads": 1}


def flop_rate(model, median_us: float, machine: dict) -> dict:
    fl = mlp_flops(model)
    rate = fl / median_us / 1e3
    return {"mlp_flops_per_query": fl, "gflops_at_median": round(rate, 2),
            "fraction_of_peak": round(rate / machine["peak_gflops_one_core"], 4)}


def single_state(fast, old, slow, pool, repeats: int, torch_repeats: int) -> dict:
    """One state a call: the fast path (and the baseline, interleaved), the fast path through
    ``velocity_into`` (no Python around the kernel) and the training path."""
    singles = [pool[i:i + 1].copy() for i in range(200)]
    # agreement on the pool (a check that the benchmark times the same maths)
    err = float(np.abs(fast.velocity(pool[:2000]) - slow(torch.from_numpy(pool[:2000]))
                       .numpy()).max())
    time_calls(fast.velocity, singles, 200)  # warm-up
    f, b = interleaved(fast, old, singles, repeats)
    bufs = [(a, np.empty_like(a), np.empty_like(a)) for a in singles]
    into = stats_us(time_calls(lambda a: fast.velocity_into(*a), bufs, repeats))
    s = stats_us(time_calls(slow, [torch.from_numpy(a) for a in singles], torch_repeats))
    out = {"fast": f, "fast_velocity_into": into, "training_path": s,
           "speedup_median": round(s["median_us"] / f["median_us"], 1),
           "max_abs_diff_2000_states": err}
    if old is not None:
        out["baseline"] = b
        out["baseline_over_fast_median"] = round(b["median_us"] / f["median_us"], 2)
    return out


def main(single_repeats: int, torch_repeats: int, cold: bool, torch_threads: int,
         baseline: str | None = None) -> dict:
    torch.set_num_threads(torch_threads)
    result: dict = {"benchmark": "inference_compute", "machine": machine()}
    single, thr, load, flops = {}, {}, {}, {"machine": peak_gflops()}
    old_compile = load_baseline(baseline)
    for name, (manifold, attractor, width) in CASES.items():
        model = trained_looking(RSDS(manifold, attractor, {"width": width}, seed=1), seed=2)
        t = time.perf_counter()
        fast = compile_field(model)
        load[name] = round(time.perf_counter() - t, 3)
        old = old_compile(model) if old_compile else None
        gen = torch.Generator().manual_seed(3)
        pool = manifold.random_uniform(10_000, generator=gen, center=model.attractor).numpy()

        def slow(x, model=model):  # this case's model (timed before the loop moves on)
            with torch.no_grad():
                return model.velocity(x)

        single[name] = single_state(fast, old, slow, pool, single_repeats, torch_repeats)
        f = single[name]["fast"]
        flops[name] = flop_rate(model, f["median_us"], flops["machine"])
        thr[name] = {}
        for n in BATCH_SIZES:
            xb = pool[:n]
            reps_fast = max(3, min(1000, 20_000 // n))
            reps_slow = max(2, min(torch_repeats, 200 // n))
            xt = torch.from_numpy(xb)
            row = {"training_path": throughput(slow, xt, reps_slow)}
            if old is None:
                row["fast"] = throughput(fast.velocity, xb, reps_fast)
            else:
                row["fast"], row["baseline"], row["baseline_cpu_over_fast"] = throughput_pair(
                    fast.velocity, old.velocity, xb, reps_fast)
            thr[name][f"N={n}"] = row
            if n == BATCH_SIZES[-1] and (os.cpu_count() or 1) > 1:
                thr[name][f"N={n}"]["fast_threads2"] = throughput(
                    lambda a, fast=fast: fast.velocity(a, threads=2), xb, reps_fast, cpu=False)
            thr[name][f"N={n}"]["speedup_cpu"] = round(
                thr[name][f"N={n}"]["fast"]["states_per_s_cpu"]
                / thr[name][f"N={n}"]["training_path"]["states_per_s_cpu"], 1)
    result["single_state"] = single
    result["throughput"] = thr
    result["flops"] = flops
    result["compile"] = {"load_from_cache_s": load}
    if cold:
        result["compile"]["cold_compile"] = cold_compile_seconds()
    result["machine"]["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    return result


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--single-repeats", type=int, default=3000)
    p.add_argument("--torch-repeats", type=int, default=30)
    p.add_argument("--no-cold-compile", action="store_true")
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--baseline", default=None,
                   help="a directory with another copy of the models/fast package to time "
                        "side by side")
    p.add_argument("--baseline-rev", default=None,
                   help="a git revision whose models/fast to time side by side")
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="rsds-baseline-") as tmp:
        base = baseline_from_rev(a.baseline_rev, Path(tmp) / "fast") if a.baseline_rev \
            else a.baseline
        print(json.dumps(main(a.single_repeats, a.torch_repeats, not a.no_cold_compile,
                              a.torch_threads, base), indent=2))
