"""``rsds eval lasa``: the paper's LASA-on-S^2 study (section 4.1, appendix F).

    rsds eval lasa [--shapes S ...] [--seeds N] [--epochs N] [--subsample K] [--jobs J] --out DIR

For every shape and seed it trains RSDS and EuclideanFlow on the 6 training demonstrations
and evaluates three methods: RSDS, EuclideanFlow, and Projected EuclideanFlow, which is the
EuclideanFlow model with its velocities projected on the tangent space and integrated with Exp
(the paper's appendix F: "Projected EuclideanFlow and EuclideanFlow share the same models";
``--train-projected`` trains it on its own instead).  It writes to DIR:

    results.csv          one row per shape, method and seed (docs/metrics.md defines the columns)
    results.md           the table: mean over seeds, with the spread
    fig_field_<shape>.png       learned fields, demonstrations, reproductions (paper fig. 3, 6)
    fig_stability_<shape>.png   the 1000 stability rollouts coloured by success (paper fig. 4)
    fig_metrics.png             success rate, velocity MSE, DTWD per model (paper fig. 5)
    models/<shape>_<method>_s<seed>.rsds

Rows are appended to results.csv as models finish; ``--resume`` skips the (shape, seed) units
already there, so an interrupted study continues where it stopped.  ``--first-seed`` splits
the seeds over several runs (concatenate their results.csv, then ``--summarize``), and
``--reuse-models`` evaluates the saved models again instead of training (same numbers: the
evaluation is deterministic).
"""

from __future__ import annotations

import argparse
import csv
import ctypes
import json
import math
import signal
import sys
import time
from pathlib import Path

METHODS = ("rsds", "euclidean_flow", "projected_euclidean_flow")
TRAINED = {"rsds": "rsds", "euclidean_flow": "euclidean_flow",
           "projected_euclidean_flow": "euclidean_flow"}  # which trained model a method uses

REPRO_DT = 0.02  # s, Exp-Euler step of the reproductions from the demonstrations' starts
RANDOM_STARTS_PER_DEMO = 3  # figure: black reproductions from random points near each start
RANDOM_START_RADIUS = 0.05  # rad, geodesic distance of those points from the start

COLUMNS = ["shape", "method", "seed", "success_rate", "dtwd", "dtwd_train", "velocity_mse",
           "velocity_mse_train", "train_time_s", "eval_time_s", "epochs", "final_loss",
           "off_manifold", "subsample", "radius", "shared_model", "error"]


# --- arguments ------------------------------------------------------------------------------
def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _radius(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of radians, got {text!r}") from None
    if not 0.0 < value < math.pi:
        raise argparse.ArgumentTypeError(f"radius must be in (0, pi) rad, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from .lasa import DEFAULT_RADIUS, DEFAULT_SUBSAMPLE, PAPER_SHAPES

    parser = argparse.ArgumentParser(
        prog="rsds eval", description="Reproduce the paper's studies.")
    sub = parser.add_subparsers(dest="study", required=True, metavar="STUDY")
    p = sub.add_parser("lasa", help="LASA handwriting on S^2: RSDS vs (Projected) EuclideanFlow",
                       description="Train and evaluate RSDS, EuclideanFlow and Projected "
                                   "EuclideanFlow on LASA shapes projected onto S^2.")
    p.add_argument("--shapes", nargs="+", default=list(PAPER_SHAPES), metavar="SHAPE",
                   help="LASA shapes (default: the paper's seven: %(default)s)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS,
                   metavar="METHOD", help=f"methods to evaluate (default: all; {', '.join(METHODS)})")
    p.add_argument("--seeds", type=_positive_int, default=3, help="N seeds (default 3)")
    p.add_argument("--first-seed", type=int, default=0,
                   help="seeds are FIRST..FIRST+N-1 (default 0); lets runs split the seeds")
    p.add_argument("--epochs", type=_positive_int, default=2000,
                   help="training epochs (default 2000, the paper's)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--lr-decay-epoch", type=int, default=None,
                   help="epoch of the x0.1 learning-rate decay (default: half of --epochs, "
                        "the paper's 1000 of 2000)")
    p.add_argument("--subsample", type=_positive_int, default=DEFAULT_SUBSAMPLE,
                   help="keep every k-th of the 1000 samples per demonstration (default "
                        "%(default)s)")
    p.add_argument("--radius", type=_radius, default=DEFAULT_RADIUS,
                   help="geodesic radius (rad) of a shape's farthest sample (default %(default)s)")
    p.add_argument("--n-starts", type=_positive_int, default=1000,
                   help="uniform starts of the success rate (default 1000)")
    p.add_argument("--jobs", type=_positive_int, default=1,
                   help="parallel worker processes, one torch thread each (default 1)")
    p.add_argument("--train-projected", action="store_true",
                   help="train Projected EuclideanFlow as a model of its own instead of "
                        "projecting the EuclideanFlow model (the paper's way)")
    p.add_argument("--figures", choices=("first-seed", "all", "none"), default="first-seed",
                   help="which seeds get field and stability pictures (default first-seed: seed 0 only)")
    p.add_argument("--resume", action="store_true",
                   help="keep the rows already in DIR/results.csv and skip their units")
    p.add_argument("--reuse-models", action="store_true",
                   help="evaluate DIR/models/<shape>_<method>_s<seed>.rsds where it exists "
                        "instead of training (train_time_s then comes from its metadata)")
    p.add_argument("--summarize", action="store_true",
                   help="train nothing: rewrite DIR/results.md and DIR/fig_metrics.png from "
                        "DIR/results.csv (e.g. after concatenating the rows of split runs)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    parser.lasa_parser = p  # for errors found after parsing (shape names)
    return parser


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .lasa import available_shapes

    valid = available_shapes()
    bad = [s for s in args.shapes if s not in valid]
    if bad:
        parser.lasa_parser.error(f"unknown shape(s) {', '.join(bad)}; valid shapes: {', '.join(valid)}")
    if args.lr_decay_epoch is None:
        args.lr_decay_epoch = max(1, args.epochs // 2)
    args.shapes = list(dict.fromkeys(args.shapes))
    return args


# --- one unit of work: a shape and a seed -----------------------------------------------------
def _library():
    """train / save_model from ``models`` (or its modules while ``models/__init__`` is empty)."""
    import types

    import models

    if hasattr(models, "train") and hasattr(models, "save_model"):
        return models
    from models.modelfile import save_model
    from models.training import train

    return types.SimpleNamespace(train=train, save_model=save_model)


def _train(skill, method: str, args, seed: int, progress: bool):
    import torch

    start = time.perf_counter()
    # samples_per_demo=None: the data are already subsampled by load_shape(subsample=...).
    model = _library().train(skill.train_demos, skill.manifold, method=method,
                             epochs=args.epochs, lr=args.lr, lr_decay_epoch=args.lr_decay_epoch,
                             seed=seed, dtype=torch.float64, progress=progress,
                             samples_per_demo=None)
    return model, time.perf_counter() - start


def _as_projected(model):
    """The Projected EuclideanFlow view of a trained EuclideanFlow model (same weights)."""
    import copy

    projected = copy.deepcopy(model)
    projected.projected = True
    return projected


def _steps(t) -> int:
    return int(math.ceil(float(t[-1] - t[0]) / REPRO_DT))


def evaluate_model(model, skill, *, n_starts: int = 1000, seed: int = 0,
                   want_paths: bool = False) -> tuple[dict, dict]:
    """Metrics of one trained model on one skill (docs/metrics.md), and, with want_paths,
    the paths the figures need: reproductions and the stability rollouts."""
    import torch

    from . import metrics

    m = skill.manifold
    row: dict = {}
    paths: dict = {}
    starts = torch.stack([x[0] for x, _ in skill.demos])
    steps = [_steps(t) for t in skill.times]
    n_demo = len(steps)
    if want_paths:
        # the figure's black rollouts, from random points near each start, in the same batch
        gen = torch.Generator().manual_seed(1000 + seed)
        centre = starts.repeat_interleave(RANDOM_STARTS_PER_DEMO, dim=0)
        u = m.proju(centre, torch.randn(centre.shape, generator=gen, dtype=centre.dtype))
        u = RANDOM_START_RADIUS * u / u.norm(dim=-1, keepdim=True)
        starts = torch.cat([starts, m.expmap(centre, u)])
        steps = steps + [k for k in steps for _ in range(RANDOM_STARTS_PER_DEMO)]
    rollouts = metrics.reproduce(model, starts, REPRO_DT, steps)
    repros = rollouts[:n_demo]
    test_x, test_v = skill.test_demo
    row["dtwd"] = metrics.dtwd(m, test_x, repros[-1])
    row["dtwd_train"] = float(sum(metrics.dtwd(m, x, r) for (x, _), r in
                                  zip(skill.train_demos, repros[:-1])) / len(skill.train_demos))
    row["velocity_mse"] = metrics.velocity_mse(model, test_x, test_v)
    xs = torch.cat([x for x, _ in skill.train_demos])
    vs = torch.cat([v for _, v in skill.train_demos])
    row["velocity_mse_train"] = metrics.velocity_mse(model, xs, vs)
    row["off_manifold"] = max(metrics.max_off_manifold(m, r) for r in repros)
    stab = metrics.stability(model, n_starts=n_starts, seed=seed, keep_paths=want_paths)
    row["success_rate"] = 100.0 * stab["success_rate"]
    if want_paths:
        paths["repro"] = [r.numpy() for r in repros]
        paths["random"] = [r.numpy() for r in rollouts[n_demo:]]
        paths["stability"] = stab
    return row, paths


def run_unit(task: dict) -> list[dict]:
    """Train and evaluate every requested method for one (shape, seed); returns its rows."""
    import torch

    torch.set_num_threads(task["threads"])
    from .lasa import load_shape

    args = argparse.Namespace(**task["args"])
    shape, seed = task["shape"], task["seed"]
    skill = load_shape(shape, radius=args.radius, subsample=args.subsample)
    out = Path(args.out)
    want_paths = task["figures"]
    trained: dict = {}
    rows, figure_data = [], {}
    for method in args.methods:
        base = method if args.train_projected else TRAINED[method]
        saved = out / "models" / f"{shape}_{base}_s{seed}.rsds"
        if base not in trained and getattr(args, "reuse_models", False) and saved.exists():
            from models import load_model

            model = load_model(saved)
            trained[base] = (model, float(model.metadata.get("train_time_s", float("nan"))))
        if base not in trained:
            try:
                trained[base] = _train(skill, base, args, seed, progress=task["progress"])
                _library().save_model(trained[base][0], saved)
            except (RuntimeError, ValueError) as exc:  # e.g. a non-invertible chart step
                trained[base] = (None, str(exc))
        model, train_time = trained[base]
        if model is None:
            rows.append(_failed_row(shape, method, seed, args, train_time))
            continue
        shared = base != method
        if shared:
            model = _as_projected(model)
        start = time.perf_counter()
        row, paths = evaluate_model(model, skill, n_starts=args.n_starts, seed=0,
                                    want_paths=want_paths)
        history = model.metadata.get("loss_history") or [float("nan")]
        row.update(shape=shape, method=method, seed=seed, train_time_s=train_time,
                   eval_time_s=time.perf_counter() - start, epochs=args.epochs,
                   final_loss=float(history[-1]), subsample=args.subsample, radius=args.radius,
                   shared_model=shared, error="")
        rows.append(row)
        if want_paths:
            figure_data[method] = (model, paths)
    if want_paths:
        write_figures(out, shape, seed, skill, figure_data)
    return rows


def _failed_row(shape, method, seed, args, error: str) -> dict:
    """A training failure is a result too: success 0, metrics NaN, the reason kept."""
    nan = float("nan")
    return dict(shape=shape, method=method, seed=seed, success_rate=0.0, dtwd=nan,
                dtwd_train=nan, velocity_mse=nan, velocity_mse_train=nan, train_time_s=nan,
                eval_time_s=nan, epochs=args.epochs, final_loss=nan, off_manifold=nan,
                subsample=args.subsample, radius=args.radius, shared_model=False,
                error=error.replace("\n", " ")[:300])


# --- outputs ---------------------------------------------------------------------------------
def write_figures(out: Path, shape: str, seed: int, skill, figure_data: dict) -> None:
    from . import figures

    plt = figures._plt()
    methods = [m for m in METHODS if m in figure_data]
    demos = [x.numpy() for x, _ in skill.demos]
    suffix = "" if seed == 0 else f"_s{seed}"
    fig, axes = plt.subplots(1, len(methods), figsize=(4.6 * len(methods), 4.9), squeeze=False)
    for ax, method in zip(axes[0], methods):
        model, paths = figure_data[method]
        im = figures.plot_field(ax, model, demos, paths["repro"], paths["random"],
                                title=f"{figures.METHOD_LABELS[method]}: {shape}")
        fig.colorbar(im, ax=ax, shrink=0.7, label="speed (rad/s)")
    fig.tight_layout()
    fig.savefig(out / f"fig_field_{shape}{suffix}.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, len(methods), figsize=(4.2 * len(methods), 8.4), squeeze=False)
    for j, method in enumerate(methods):
        stab = figure_data[method][1]["stability"]
        figures.plot_stability(
            axes[:, j], stab["paths"], stab["success"],
            title=f"{figures.METHOD_LABELS[method]}: {100 * stab['success_rate']:.1f}% succeed")
    axes[0, 0].text(-1.25, 0, "seen from the goal", rotation=90, va="center", fontsize=9)
    axes[1, 0].text(-1.25, 0, "from the opposite side", rotation=90, va="center", fontsize=9)
    fig.suptitle(f"{shape}: {stab['paths'].shape[1]} rollouts from uniform starts on S²")
    fig.tight_layout()
    fig.savefig(out / f"fig_stability_{shape}{suffix}.png", dpi=110)
    plt.close(fig)


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def append_rows(path: Path, rows: list[dict]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r[k]) for k in COLUMNS})


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _stats(values: list[float]) -> tuple[float, float]:
    n = len(values)
    mean = sum(values) / n
    std = (sum((v - mean) ** 2 for v in values) / (n - 1)) ** 0.5 if n > 1 else 0.0
    return mean, std


def results_table(rows: list[dict]) -> str:
    """Markdown: one line per shape and method, mean +- std over seeds (min for success)."""
    from .figures import METHOD_LABELS

    shapes = list(dict.fromkeys(r["shape"] for r in rows))
    lines = ["| shape | method | seeds | success rate % (min) | DTWD test (rad) | "
             "DTWD train (rad) | velocity MSE test (rad²/s²) | train time (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in shapes:
        for m in METHODS:
            sel = [r for r in rows if r["shape"] == s and r["method"] == m]
            if not sel:
                continue
            sr = [float(r["success_rate"]) for r in sel]
            d, dt_, mse, tt = ([float(r[k]) for r in sel] for k in
                               ("dtwd", "dtwd_train", "velocity_mse", "train_time_s"))
            md, sd = _stats(d)
            mdt, sdt = _stats(dt_)
            mm, sm = _stats(mse)
            mt, _ = _stats(tt)
            shared = any(str(r["shared_model"]) == "True" for r in sel)
            lines.append(
                f"| {s} | {METHOD_LABELS[m]} | {len(sel)} | {_stats(sr)[0]:.2f} ({min(sr):.1f}) | "
                f"{md:.4f} ± {sd:.4f} | {mdt:.4f} ± {sdt:.4f} | {mm:.4g} ± {sm:.2g} | "
                f"{mt:.0f}{' (shared)' if shared else ''} |")
    lines.append("")
    lines.append("| method | models | mean success % | models at 100% | mean DTWD test (rad) |")
    lines.append("| --- | --- | --- | --- | --- |")
    for m in METHODS:
        sel = [r for r in rows if r["method"] == m]
        if not sel:
            continue
        sr = [float(r["success_rate"]) for r in sel]
        full = sum(v >= 100.0 for v in sr)
        lines.append(f"| {METHOD_LABELS[m]} | {len(sel)} | {_stats(sr)[0]:.2f} | {full}/{len(sel)} | "
                     f"{_stats([float(r['dtwd']) for r in sel])[0]:.4f} |")
    return "\n".join(lines) + "\n"


def write_summary(out: Path, rows: list[dict], args, wall_s: float) -> None:
    from .figures import plot_metrics

    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    in_rows = {k: sorted({r[k] for r in rows}) for k in ("epochs", "subsample", "radius")}
    text = ["# LASA on S²: RSDS vs EuclideanFlow", "",
            f"Command: `rsds eval {' '.join(args.argv)}`  ", f"Wall time: {wall_s:.0f} s  ",
            f"Settings of the rows: `{json.dumps(in_rows)}`  ",
            f"Settings of this command: `{json.dumps(settings, sort_keys=True)}`", "",
            results_table(rows)]
    (out / "results.md").write_text("\n".join(text))
    plot_metrics(rows, out / "fig_metrics.png")


# --- the command -----------------------------------------------------------------------------
def main(argv: list[str]) -> int:
    args = parse_args(argv)
    args.argv = list(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    (out / "models").mkdir(exist_ok=True)
    csv_path = out / "results.csv"
    if args.summarize:
        rows = read_rows(csv_path)
        if not rows:
            print(f"rsds eval lasa: no rows in {csv_path}", file=sys.stderr)
            return 1
        write_summary(out, rows, args, 0.0)
        print(results_table(rows))
        return 0
    done = set()
    if args.resume:
        done = {(r["shape"], int(r["seed"])) for r in read_rows(csv_path)}
    elif csv_path.exists():
        csv_path.unlink()
    from tqdm import tqdm

    task_args = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    tasks = [{"shape": s, "seed": seed, "args": task_args, "threads": 1, "progress": args.jobs == 1,
              "figures": args.figures == "all" or (args.figures == "first-seed" and seed == 0)}
             for seed in range(args.first_seed, args.first_seed + args.seeds)
             for s in args.shapes if (s, seed) not in done]
    print(f"rsds eval lasa: {len(tasks)} (shape, seed) units, methods {args.methods}, "
          f"{args.epochs} epochs, subsample {args.subsample}, {args.jobs} job(s) -> {out}",
          file=sys.stderr)
    start = time.perf_counter()
    bar = tqdm(total=len(tasks), desc="shapes x seeds", unit="unit", file=sys.stderr)
    if args.jobs == 1:
        for task in tasks:
            bar.set_postfix_str(f"{task['shape']} seed {task['seed']}")
            append_rows(csv_path, run_unit(task))
            bar.update()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn"),
                                 initializer=_exit_with_parent) as pool:
            futures = {pool.submit(run_unit, t): t for t in tasks}
            for fut in as_completed(futures):
                t = futures[fut]
                append_rows(csv_path, fut.result())
                bar.set_postfix_str(f"done {t['shape']} seed {t['seed']}")
                bar.update()
    bar.close()
    rows = read_rows(csv_path)
    write_summary(out, rows, args, time.perf_counter() - start)
    print(results_table(rows))
    print(f"wrote {csv_path}, {out / 'results.md'} and pictures in {out}", file=sys.stderr)
    return 0


def _exit_with_parent() -> None:
    """Pool initializer: a worker is killed when the study's process dies (PR_SET_PDEATHSIG),
    so that stopping ``rsds eval lasa`` with any signal never leaves training running."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: Ctrl-C still reaches the whole group
        pass


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
