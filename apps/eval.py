"""``rsds eval lasa`` and ``rsds eval rlasa``: the command line of the paper's LASA-on-S^2
study and of the same study on R-LASA (``skills.study``).

    rsds eval lasa [--shapes S ...|all] [--seeds N] [--epochs N] [--subsample K] [--jobs J]
                   --out DIR
    rsds eval rlasa --manifold {uq,spd} [the same options, but --radius] --out DIR

It writes to DIR what ``skills.study.run`` writes (results.csv, results.md, the figures and
the models) and prints the table on stdout.  ``--resume`` continues an interrupted study,
``--first-seed`` splits the seeds over several runs (concatenate their results.csv, then
``--summarize``), ``--reuse-models`` evaluates the saved models again instead of training.
Defaults are those of ``skills.study.LasaStudy`` and ``models.TrainSettings`` (the paper's).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from apps._args import key_value
from models import TrainSettings
from skills import study as lasa_study
from skills.benchmarks import benchmark
from skills.evaluate import STUDY_METHODS
from skills.lasa import PAPER_SHAPES
from skills.report import results_table

DEFAULTS = {f.name: f.default for f in dataclasses.fields(lasa_study.Study)
            if f.default is not dataclasses.MISSING}
RLASA_MANIFOLDS = {"uq": "rlasa-uq", "spd": "rlasa-spd"}  # --manifold -> skills.benchmarks
TRAINING = TrainSettings()  # the library's defaults are the paper's


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _radians(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of radians, got {text!r}") from None


def _add_study_options(p: argparse.ArgumentParser, *, lasa: bool) -> None:
    p.add_argument("--shapes", nargs="+", default=list(PAPER_SHAPES), metavar="SHAPE",
                   help="shape names, or 'all' for all 30 (default: the paper's seven: "
                        "%(default)s)")
    p.add_argument("--methods", nargs="+", default=list(STUDY_METHODS), choices=STUDY_METHODS,
                   metavar="METHOD",
                   help=f"methods to evaluate (default: all; {', '.join(STUDY_METHODS)}; "
                        "geodesic is the no-learning reference)")
    p.add_argument("--seeds", type=_positive_int, default=DEFAULTS["seeds"],
                   help="N seeds (default %(default)s)")
    p.add_argument("--first-seed", type=int, default=DEFAULTS["first_seed"],
                   help="seeds are FIRST..FIRST+N-1 (default %(default)s); lets runs split "
                        "the seeds")
    p.add_argument("--epochs", type=_positive_int, default=TRAINING.epochs,
                   help="training epochs (default %(default)s, the paper's)")
    p.add_argument("--lr", type=float, default=TRAINING.lr,
                   help="Adam learning rate (default %(default)g)")
    p.add_argument("--lr-decay-epoch", type=int, default=None,
                   help="epoch of the x0.1 learning-rate decay (default: half of --epochs, "
                        "the paper's 1000 of 2000)")
    p.add_argument("--set", type=key_value, action="append", default=[], metavar="KEY=VALUE",
                   dest="settings",
                   help="any other training setting (models.TrainSettings), e.g. --set "
                        "speed_weight=1; repeatable")
    p.add_argument("--subsample", type=_positive_int, default=DEFAULTS["subsample"],
                   help="keep every k-th of the 1000 samples per demonstration (default "
                        "%(default)s)")
    if lasa:
        p.add_argument("--radius", type=_radians, default=DEFAULTS["radius"],
                       help="geodesic radius (rad) of a shape's farthest sample (default "
                            "%(default)s)")
    p.add_argument("--n-starts", type=_positive_int, default=DEFAULTS["n_starts"],
                   help="random starts of the success rate (default %(default)s; uniform on "
                        "spheres, in a geodesic ball on SPD: docs/metrics.md)")
    p.add_argument("--jobs", type=_positive_int, default=DEFAULTS["jobs"],
                   help="parallel worker processes, one torch thread each (default %(default)s)")
    p.add_argument("--train-projected", action="store_true",
                   help="train Projected EuclideanFlow as a model of its own instead of "
                        "projecting the EuclideanFlow model (the paper's way)")
    p.add_argument("--figures", choices=lasa_study.FIGURES, default=DEFAULTS["figures"],
                   help="which seeds get field and stability pictures (default first-seed: "
                        "seed 0 only)")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows already in DIR/results.csv and skip their units")
    p.add_argument("--reuse-models", action="store_true",
                   help="evaluate DIR/models/<shape>_<method>_s<seed>.rsds where it exists "
                        "instead of training (train_time_s then comes from its metadata)")
    p.add_argument("--summarize", action="store_true",
                   help="train nothing: rewrite DIR/results.md and DIR/fig_metrics.png from "
                        "DIR/results.csv (e.g. after concatenating the rows of split runs)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rsds eval", description="Reproduce the paper's studies.")
    sub = parser.add_subparsers(dest="study", required=True, metavar="STUDY")
    p = sub.add_parser("lasa", help="LASA handwriting on S^2: RSDS vs (Projected) EuclideanFlow",
                       description="Train and evaluate RSDS, EuclideanFlow and Projected "
                                   "EuclideanFlow on LASA shapes projected onto S^2, beside "
                                   "the geodesic field.")
    _add_study_options(p, lasa=True)
    r = sub.add_parser("rlasa", help="R-LASA on S^3 or SPD(2): RSDS vs (Projected) "
                                     "EuclideanFlow",
                       description="Train and evaluate RSDS, EuclideanFlow and Projected "
                                   "EuclideanFlow on the Riemannian LASA benchmark (SDS-RM's "
                                   "data) on unit quaternions or 2x2 SPD matrices, beside the "
                                   "geodesic field.")
    r.add_argument("--manifold", required=True, choices=sorted(RLASA_MANIFOLDS),
                   help="uq: unit quaternions (S^3); spd: SPD(2), affine-invariant metric")
    _add_study_options(r, lasa=False)
    # for errors found after parsing (shape names, ranges)
    parser.study_parsers = {"lasa": p, "rlasa": r}
    return parser


def parse_args(argv: list[str]) -> tuple[lasa_study.Study, argparse.Namespace]:
    """The study the command asks for, and the parsed options; exit 2 with a clear message
    on bad options (``LasaStudy`` and ``TrainSettings`` say what is wrong)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.lr_decay_epoch is None:
        args.lr_decay_epoch = max(1, args.epochs // 2)
    name = "lasa" if args.study == "lasa" else RLASA_MANIFOLDS[args.manifold]
    if args.shapes == ["all"]:
        args.shapes = list(benchmark(name).shapes())
    args.shapes = list(dict.fromkeys(args.shapes))
    own = {"epochs", "lr", "lr_decay_epoch", "samples_per_demo", "method", "seed"}
    taken = sorted(own.intersection(dict(args.settings)))
    if taken:
        parser.study_parsers[args.study].error(
            f"--set {taken[0]}: set by the study or by its own option, not by --set")
    try:
        training = TrainSettings.from_dict({
            **dict(args.settings), "epochs": args.epochs, "lr": args.lr,
            "lr_decay_epoch": args.lr_decay_epoch, "samples_per_demo": None})
        study = lasa_study.Study(
            out=args.out, benchmark=name, training=training, shapes=tuple(args.shapes),
            methods=tuple(args.methods), seeds=args.seeds, first_seed=args.first_seed,
            subsample=args.subsample, radius=getattr(args, "radius", DEFAULTS["radius"]),
            n_starts=args.n_starts,
            jobs=args.jobs, train_projected=args.train_projected, figures=args.figures,
            resume=args.resume, reuse_models=args.reuse_models)
    except ValueError as exc:
        parser.study_parsers[args.study].error(str(exc))
    return study, args


def main(argv: list[str]) -> int:
    study, args = parse_args(argv)
    command = f"rsds eval {' '.join(argv)}"
    # results.md records the command's own options, as given (the seeds, not each unit's)
    record = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    record["argv"] = list(argv)
    if args.summarize:
        try:
            rows = lasa_study.summarize(study, command=command, record=record)
        except ValueError as exc:
            print(f"rsds eval {args.study}: {exc}", file=sys.stderr)
            return 1
        print(results_table(rows, benchmark(study.benchmark).distance))
        return 0
    rows = lasa_study.run(study, command=command, record=record)
    print(results_table(rows, benchmark(study.benchmark).distance))
    out = study.out
    print(f"wrote {out / 'results.csv'}, {out / 'results.md'} and pictures in {out}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
