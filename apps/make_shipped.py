"""Teach, record and train the shipped pose skills, written to ``skills/shipped/``.

    .venv/bin/python -m apps.make_shipped [--epochs 800] [--tasks grasp draw] [--out DIR]
                                          [--from-recordings]

For each task of the scripted teacher (skills/teacher.py), ten demonstrations are taught by
hand guiding in the simulator (apps/teach.py `record_task`) and written as
``<task>_demos.npz`` (poses and times, no velocities); they are preprocessed
(skills/preprocess.py) and nine train the skill, the tenth is held out. With
``--from-recordings`` the committed recordings are read instead of taught again, so that a
retraining changes the model only. The files are committed, so a fresh clone serves them
without training; this script is how they were made (its settings are stored in each model's
metadata).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from apps.teach import record_task, save_recordings
from models import save_model, success_rate, train
from models.manifolds import pose_manifold
from services.trainer.demofile import load_demos
from skills.preprocess import DEFAULTS, preprocess
from skills.teacher import TASKS

SHIPPED = Path(__file__).resolve().parent.parent / "skills" / "shipped"
N_DEMOS = 10
RATE_HZ = 10.0
# The far-field prior's weight per task (models/far_field.py; docs/results.md, issue 12): the
# draw's first leg runs 90 degrees away from its goal, and without the prior its field leads
# starts near the goal back to where the V begins; the grasp approaches from the goal's side,
# where the prior only costs fidelity.
FAR_WEIGHT = {"grasp": 0.0, "draw": 0.2}


def recordings_for(task: str, args) -> list:
    """[(times, poses), ...]: taught now and written to ``--out``, or read from the committed
    file with ``--from-recordings``."""
    if args.from_recordings:
        path = SHIPPED / f"{task}_demos.npz"
        _, stored = load_demos(path)
        print(f"{task}: {len(stored)} recorded demonstrations read from {path}")
        return [(times, poses) for poses, times in stored]
    t0 = time.time()
    recordings = record_task(task, N_DEMOS, seed=args.seed, rate_hz=RATE_HZ)
    demo_file = save_recordings(Path(args.out) / f"{task}_demos.npz", recordings, task=task,
                                rate_hz=RATE_HZ, robot="panda",
                                extra={"teacher": f"skills.teacher.guide_paths({task!r}, "
                                                  f"{N_DEMOS}, seed={args.seed})"})
    print(f"{task}: {N_DEMOS} demonstrations taught in {time.time() - t0:.0f} s -> {demo_file}")
    return recordings


def make(task: str, args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    recordings = recordings_for(task, args)
    demos = preprocess(recordings, pose_manifold().spec(), target=TASKS[task].target,
                       rate_hz=RATE_HZ)
    t1 = time.time()
    model = train(demos[:-1], pose_manifold(), epochs=args.epochs, lr=args.lr,
                  lr_decay_epoch=int(args.epochs * 2 / 3), seed=args.seed,
                  far_weight=FAR_WEIGHT[task] if args.far_weight is None else args.far_weight,
                  width=args.width,
                  validation=demos[-1:], progress=True)
    rate = success_rate(model, n_starts=200, seed=0, radius=0.3)
    model.metadata.update({
        "skill": task, "version": 1, "description": TASKS[task].description,
        "train_seconds": time.time() - t1, "success_rate_200": float(rate),
        "demos": f"skills/shipped/{task}_demos.npz: {N_DEMOS} taught by hand guiding, "
                 f"{N_DEMOS - 1} train + 1 held out",
        "preprocess": {**DEFAULTS, "rate_hz": RATE_HZ}})
    save_model(model, out / f"{task}.rsds")
    print(f"wrote {out / f'{task}.rsds'}: success {rate:.3f}, {time.time() - t1:.0f} s")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=800)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=None,
                        help="hidden width of the flow's MLP (default: the library's, 16 here)")
    parser.add_argument("--far-weight", type=float, default=None,
                        help="weight of the far-field prior for every task (default: per task, "
                             f"{FAR_WEIGHT}; docs/results.md says what it trades)")
    parser.add_argument("--from-recordings", action="store_true",
                        help="train on the committed skills/shipped/<task>_demos.npz instead "
                             "of teaching again")
    parser.add_argument("--tasks", nargs="+", default=sorted(TASKS), choices=sorted(TASKS))
    parser.add_argument("--out", default=str(SHIPPED),
                        help="folder of the demonstrations and models (default: the shipped one)")
    args = parser.parse_args(argv)
    for task in args.tasks:
        make(task, args)
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    raise SystemExit(main())
