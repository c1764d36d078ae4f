"""Cost of one training epoch (full-batch Adam step) on a LASA shape, variants side by side.

    .venv/bin/python bench/bench_epoch.py [--benchmark lasa] [--shape PShape] [--rounds 5]
                                          [--epochs 12] [--variants f64 f32 threads2 ...]

Each variant is a set of ``TrainSettings`` overrides (below). The variants run in turn,
``--rounds`` times, each time a short ``models.train`` of ``--epochs`` epochs, so that a load
change on this shared machine hits every variant alike; a round's figure is the median
interval between epochs (the callback's clock: forward, backward and the Adam step, without
the k-means and checks before and after). ``--benchmark`` picks the data: LASA on S² (the
default), R-LASA on S³ (``rlasa-uq``) or on SPD(2) (``rlasa-spd``). Reported per variant: the
median over the rounds, and its ratio to the first variant's. JSON on stdout; the load average
beside it.

Variants:
    f64        the defaults: float64, one torch thread, 100 samples per demonstration
    f32        float32 weights and data (``dtype="float32"``)
    threads2   two torch threads
    s51        51 samples per demonstration (every 20th of the 1000)
    steps4     4 steps per chart instead of 8 (16 chart steps: a different, coarser psi)
    f32s51     float32 at 51 samples
    f32steps4  float32 and 4 steps per chart (bench_training.py's q600)
    f32steps4s51  the same at 51 samples
    compiled, f32steps4compiled, threads2compiled, compileds51   f64, f32steps4, threads2 and
               s51 with each chart step one ``torch.compile``d graph (``compile_steps``; needs
               a C++ compiler). Its compile time is in ``to_first_epoch_s`` of the first round
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

VARIANTS = {
    "f64": ({}, 10),
    "f32": ({"dtype": "float32"}, 10),
    "threads2": ({"num_threads": 2}, 10),
    "s51": ({}, 20),
    "steps4": ({"steps_per_chart": 4}, 10),
    "f32s51": ({"dtype": "float32"}, 20),
    "f32steps4": ({"dtype": "float32", "steps_per_chart": 4}, 10),
    "f32steps4s51": ({"dtype": "float32", "steps_per_chart": 4}, 20),
    "compiled": ({"compile_steps": True}, 10),
    "f32steps4compiled": ({"dtype": "float32", "steps_per_chart": 4, "compile_steps": True}, 10),
    "threads2compiled": ({"num_threads": 2, "compile_steps": True}, 10),
    "compileds51": ({"compile_steps": True}, 20),
}


def epoch_time(bench: str, shape: str, overrides: dict, subsample: int, epochs: int
               ) -> tuple[float, float, float]:
    """(median wall time between consecutive epochs, time to the end of the first epoch
    (with any compiling), the final loss) of one short training."""
    import models
    from skills.benchmarks import benchmark
    from skills.lasa import DEFAULT_RADIUS

    skill = benchmark(bench).load(shape, subsample=subsample, radius=DEFAULT_RADIUS)
    stamps: list[float] = []
    settings = models.TrainSettings(epochs=epochs, samples_per_demo=None, seed=0,
                                    **{"num_threads": 1, **overrides})
    start = time.perf_counter()
    model = models.train(skill.train_demos, skill.manifold, settings, progress=False,
                         callback=lambda e, loss: stamps.append(time.perf_counter()))
    per_epoch = statistics.median(b - a for a, b in zip(stamps[:-1], stamps[1:], strict=True))
    return per_epoch, stamps[0] - start, model.metadata["final_loss"]


def main(argv: list[str] | None = None) -> int:
    from skills.benchmarks import BENCHMARKS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--benchmark", default="lasa", choices=sorted(BENCHMARKS))
    parser.add_argument("--shape", default="PShape")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--epochs", type=int, default=12)
    args = parser.parse_args(argv)
    import torch

    load0 = os.getloadavg()
    times: dict[str, list[float]] = {v: [] for v in args.variants}
    first: dict[str, list[float]] = {v: [] for v in args.variants}
    final: dict[str, float] = {}
    for _ in range(args.rounds):
        for name in args.variants:
            overrides, subsample = VARIANTS[name]
            t, t0, final[name] = epoch_time(args.benchmark, args.shape, overrides, subsample,
                                            args.epochs)
            times[name].append(t)
            first[name].append(round(t0, 2))
    base = statistics.median(times[args.variants[0]])
    rows = [{"variant": name, "s_per_epoch": round(statistics.median(t), 5),
             "ratio": round(statistics.median(t) / base, 3),
             "rounds_s": [round(x, 5) for x in t], "to_first_epoch_s": first[name],
             "final_loss": final[name]} for name, t in times.items()]
    print(json.dumps({"benchmark": "training-epoch", "data": args.benchmark, "shape": args.shape,
                      "rounds": args.rounds, "epochs": args.epochs,
                      "torch": torch.__version__, "python": platform.python_version(),
                      "cpu_count": os.cpu_count(),
                      "load_avg_before": [round(x, 2) for x in load0],
                      "load_avg_after": [round(x, 2) for x in os.getloadavg()],
                      "results": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
