"""The speed loss (``speed_weight``) beside the velocity MSE alone, at the study's quick setting.

    .venv/bin/python bench/bench_speed_loss.py [--cases rlasa-spd:WShape:0 lasa:WShape:0 ...]
                                               [--weights 0 1] [--epochs 200]

For each case BENCHMARK:SHAPE:SEED (benchmarks of ``skills.benchmarks``: lasa, rlasa-uq,
rlasa-spd) and each weight, trains RSDS as ``rsds eval`` does (subsample 20, lr 1e-2 decayed
x0.1 at 3/4 of the epochs, one thread) and evaluates it with ``skills.evaluate`` (DTWD to the
held-out demonstration and the mean over the training ones, velocity MSE, success from 200
starts).  One JSON object per line on stdout, the weights of one case side by side.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import TrainSettings  # noqa: E402 -- after the path set-up above
from skills.benchmarks import benchmark  # noqa: E402
from skills.evaluate import evaluate_model, train_model  # noqa: E402

DEFAULT_CASES = ["rlasa-spd:WShape:0", "rlasa-spd:WShape:1", "rlasa-spd:WShape:2",
                 "rlasa-spd:GShape:0", "rlasa-spd:Sshape:0", "rlasa-spd:PShape:0",
                 "rlasa-uq:WShape:0", "rlasa-uq:PShape:0", "rlasa-uq:Sshape:0",
                 "lasa:WShape:0", "lasa:Sshape:0", "lasa:GShape:0"]


def run_case(case: str, weights: list[float], epochs: int) -> dict:
    name, shape, seed = case.split(":")
    bench = benchmark(name)
    skill = bench.load(shape, subsample=20, radius=1.0)
    out = {"case": case}
    for w in weights:
        settings = TrainSettings(samples_per_demo=None, epochs=epochs, lr=1e-2,
                                 lr_decay_epoch=max(1, epochs * 3 // 4), speed_weight=w)
        model, seconds = train_model(skill, settings, method="rsds", seed=int(seed))
        row, _ = evaluate_model(model, skill, n_starts=200, seed=0, want_paths=False,
                                start_radius=bench.start_radius(skill))
        out[f"speed_weight_{w:g}"] = {k: row[k] for k in ("dtwd", "dtwd_train", "velocity_mse",
                                                          "success_rate")}
        out[f"speed_weight_{w:g}"]["train_s"] = round(seconds, 1)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=DEFAULT_CASES, metavar="BENCHMARK:SHAPE:SEED")
    p.add_argument("--weights", nargs="+", type=float, default=[0.0, 1.0])
    p.add_argument("--epochs", type=int, default=200)
    args = p.parse_args()
    torch.set_num_threads(1)
    for case in args.cases:
        print(json.dumps(run_case(case, args.weights, args.epochs)), flush=True)


if __name__ == "__main__":
    main()
