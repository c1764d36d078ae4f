"""``rsds train``: submit a training job and follow it with a progress bar.

    rsds train NAME --demos FILE.npz [--epochs N] [--set KEY=VALUE ...]
    rsds train NAME --demos lasa:GShape [--radius 1.0] [--subsample 10]

FILE is a demonstration file (services/trainer/demofile.py, docs/trainer.md); ``lasa:<shape>``
takes a LASA shape projected onto S^2 by ``skills.lasa``. Exit status: 0 succeeded, 1 failed
or canceled, 2 refused or unreachable.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from apps._args import key_value
from services.trainer.demofile import DemoFileError, load_demos


def lasa_demos(shape: str, *, radius: float, subsample: int) -> tuple[dict, list]:
    """(manifold spec, demonstrations) of a LASA shape on S^2, all 7 demonstrations."""
    from skills.lasa import load_shape

    skill = load_shape(shape, radius=radius, subsample=subsample)
    demos = [(x.numpy(), v.numpy()) for x, v in skill.demos]
    return skill.manifold.spec(), demos


def build_parser() -> argparse.ArgumentParser:
    # The help texts are the library's own (one definition of the kinds and the settings);
    # importing models costs the torch import, a few seconds, on every `rsds train`.
    from models import MODEL_KINDS, TrainSettings

    helps = TrainSettings.fields_help()
    epilog = "training settings (models.TrainSettings; the trainer's own in docs/trainer.md):\n"
    epilog += "\n".join(f"  {name:<20} {text}" for name, text in helps.items())
    p = argparse.ArgumentParser(prog="rsds train", description=__doc__.splitlines()[0],
                                epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("skill", help="skill name the new model is served under")
    p.add_argument("--demos", required=True, help="a demonstration file (.npz) or lasa:<shape>")
    p.add_argument("--manifold", default=None,
                   help="override the file's manifold, e.g. S2 or R3xS3")
    p.add_argument("--epochs", type=int, default=None, help=helps["epochs"])
    p.add_argument("--lr", type=float, default=None, help=helps["lr"])
    p.add_argument("--method", default=None, help="model kind: " + " | ".join(MODEL_KINDS))
    p.add_argument("--samples-per-demo", type=int, default=None, help=helps["samples_per_demo"])
    p.add_argument("--set", dest="settings", action="append", type=key_value, default=[],
                   metavar="KEY=VALUE",
                   help="any trainer setting (below, docs/trainer.md), VALUE as JSON; repeatable")
    p.add_argument("--radius", type=float, default=1.0,
                   help="lasa: geodesic radius of the shape (rad)")
    p.add_argument("--subsample", type=int, default=10, help="lasa: keep every k-th sample")
    p.add_argument("--timeout", type=float, default=None,
                   help="give up waiting after this many s (the job goes on)")
    p.add_argument("--no-wait", action="store_true", help="print the job id and return")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from clients import RSDSError, SkillClient, TrainingFailed
    from clients.training import manifold_spec

    try:
        if args.demos.startswith("lasa:"):
            manifold, demos = lasa_demos(args.demos[5:], radius=args.radius,
                                         subsample=args.subsample)
        else:
            manifold, demos = load_demos(args.demos)
    except (DemoFileError, ValueError, KeyError) as exc:
        print(f"rsds train: {exc}", file=sys.stderr)
        return 2
    if args.manifold:
        manifold = manifold_spec(args.manifold)
    settings = dict(args.settings)
    for key in ("epochs", "lr", "method", "samples_per_demo"):
        if getattr(args, key) is not None:
            settings[key] = getattr(args, key)

    try:
        with SkillClient(timeout=10.0) as client:
            client.wait_for("trainer", timeout=30.0)
            job = client.train(args.skill, demos, manifold=manifold, **settings)
            print(f"job {job.id}: {args.skill}, {len(demos)} demonstrations", file=sys.stderr)
            if args.no_wait:
                print(job.id)
                return 0
            _follow(job, quiet=args.quiet, timeout=args.timeout)
            version = job.result(timeout=5.0)
    except TrainingFailed as exc:
        print(f"rsds train: {exc}", file=sys.stderr)
        return 1
    except RSDSError as exc:
        print(f"rsds train: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"skill": args.skill, "job": job.id, "model_version": version}))
    return 0


def _follow(job, *, quiet: bool, timeout: float | None) -> None:
    """Show the job's progress until it ends (or ``timeout`` s pass)."""
    from tqdm import tqdm

    deadline = None if timeout is None else time.monotonic() + timeout
    bar = None if quiet else tqdm(total=job.progress().epochs or None, unit="epoch",
                                  desc=job.skill, file=sys.stderr)
    try:
        for p in job:
            if bar is not None:
                if p.epochs and bar.total != p.epochs:
                    bar.total = p.epochs
                bar.n = p.epoch
                stage = p.status
                if p.status == "running" and p.message.startswith(("measuring", "validating")):
                    stage = "validating"
                post = {"status": stage}
                if p.loss is not None:
                    post["loss"] = f"{p.loss:.3g}"
                if p.eta_s is not None and p.status == "running":
                    post["eta"] = f"{p.eta_s:.0f}s"
                bar.set_postfix(post, refresh=False)
                bar.refresh()
            if deadline is not None and time.monotonic() > deadline:
                return
    finally:
        if bar is not None:
            bar.close()
    p = job.progress()
    print(f"{p.status}: {p.message}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
