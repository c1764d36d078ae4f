"""Train the shipped pose skills and write them to ``skills/shipped/``.

    .venv/bin/python -m apps.make_shipped [--epochs 1500]

The files are committed, so a fresh clone serves them without training; this script is how
they were made (its settings are stored in each file's metadata).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from models import save_model, success_rate, train
from models.manifolds import pose_manifold
from skills.pose_demos import grasp_demos

SHIPPED = Path(__file__).resolve().parent.parent / "skills" / "shipped"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=1500)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    demos = grasp_demos(seed=args.seed)
    t0 = time.time()
    model = train(demos[:-1], pose_manifold(), epochs=args.epochs, lr=args.lr,
                  lr_decay_epoch=int(args.epochs * 2 / 3), seed=args.seed, validation=demos[-1:],
                  progress=True)
    rate = success_rate(model, n_starts=200, seed=0, radius=0.3)
    model.metadata.update({
        "skill": "grasp", "version": 1,
        "description": "grasp approach: down onto the object, turning 90 deg about the tool axis",
        "train_seconds": time.time() - t0, "success_rate_200": float(rate),
        "demos": f"skills.pose_demos.grasp_demos(seed={args.seed}), 9 train + 1 held out"})
    SHIPPED.mkdir(exist_ok=True)
    save_model(model, SHIPPED / "grasp.rsds")
    print(f"wrote {SHIPPED / 'grasp.rsds'}: success {rate:.3f}, {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    raise SystemExit(main())
