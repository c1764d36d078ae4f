"""The paper's LASA-on-S^2 study (section 4.1, appendix F), and the same study on R-LASA
(S^3 and SPD(2)), as a library call.

    from skills.study import Study, run
    rows = run(Study(out=Path("out/eval"), benchmark="rlasa-spd", shapes=("GShape",), seeds=1,
                     training=TrainSettings(epochs=200, samples_per_demo=None)))

``benchmark`` is a name of ``skills.benchmarks`` (the data, the success starts, the
pictures).  For every shape and seed it trains RSDS and EuclideanFlow on the training
demonstrations (one held out) and evaluates four methods: RSDS, EuclideanFlow, Projected
EuclideanFlow, which is the EuclideanFlow model with its velocities projected on the tangent
space and integrated with Exp (the paper's appendix F: "Projected EuclideanFlow and
EuclideanFlow share the same models"; ``train_projected`` trains it on its own instead), and
the geodesic field, RSDS with the identity diffeomorphism, which learns nothing: the
reference that shows what learning adds.  It writes to ``out``:

    results.csv          one row per shape, method and seed (docs/metrics.md defines the columns)
    results.md           the table: mean over seeds, with the spread
    fig_field_<shape>.png       LASA: learned fields, demonstrations, reproductions (fig. 3, 6)
    fig_paths_<shape>.png       R-LASA: the paths in Log coordinates at the goal, and as rotated
                                frames (S^3) or ellipses (SPD) along the held-out demonstration
    fig_stability_<shape>.png   the 1000 stability starts or rollouts coloured by success
    fig_metrics.png             success rate, velocity MSE, DTWD per model (paper fig. 5)
    fig_panels.png              one panel a shape: demonstrations, RSDS's reproductions and the
                                geodesic field's paths (skills/panels.py)
    models/<shape>_<method>_s<seed>.rsds

Rows are appended to results.csv as models finish; ``resume`` skips the (shape, seed) units
already there, so an interrupted study continues where it stopped.  ``first_seed`` splits
the seeds over several runs (concatenate their results.csv, then ``summarize``), and
``reuse_models`` evaluates the saved models again instead of training (same numbers: the
evaluation is deterministic).  ``rsds eval lasa`` and ``rsds eval rlasa --manifold
{uq,spd}`` (apps/eval.py) are its command line.
"""

from __future__ import annotations

import math
import sys
import time
from concurrent.futures import as_completed
from dataclasses import dataclass, field, fields
from pathlib import Path

import torch

import models
from models import TrainSettings

from . import report
from .benchmarks import BENCHMARKS, benchmark
from .evaluate import (
    GEODESIC,
    STUDY_METHODS,
    as_projected,
    evaluate_model,
    geodesic_reference,
    train_model,
    trained_kind,
)
from .figures import plot_metrics
from .lasa import DEFAULT_RADIUS, DEFAULT_SUBSAMPLE, PAPER_SHAPES
from .panels import write_panels
from .pool import process_pool

FIGURES = ("first-seed", "all", "none")  # which seeds get field and stability pictures


def _training() -> TrainSettings:
    # the library's defaults are the paper's (2000 epochs, lr 1e-3, x0.1 at 1000); every
    # sample is used because load_shape has already subsampled the data (``subsample``)
    return TrainSettings(samples_per_demo=None)


def _positive_int(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")


@dataclass(frozen=True)
class Study:
    """What the study does.  ``training``'s method and seed are set per model by the study;
    its samples_per_demo must be None (the study subsamples the data with ``subsample``)."""

    out: Path
    benchmark: str = "lasa"  # a name of skills.benchmarks.BENCHMARKS
    training: TrainSettings = field(default_factory=_training)
    shapes: tuple[str, ...] = PAPER_SHAPES
    methods: tuple[str, ...] = STUDY_METHODS
    seeds: int = 3  # seeds first_seed .. first_seed + seeds - 1
    first_seed: int = 0
    subsample: int = DEFAULT_SUBSAMPLE  # every k-th of the 1000 samples per demonstration
    radius: float = DEFAULT_RADIUS  # LASA only: rad, geodesic radius of the farthest sample
    n_starts: int = 1000  # uniform starts of the success rate
    jobs: int = 1  # worker processes, one torch thread each
    train_projected: bool = False
    figures: str = "first-seed"  # one of FIGURES; "first-seed" is seed 0 only
    resume: bool = False
    reuse_models: bool = False

    def __post_init__(self):
        object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "shapes", tuple(dict.fromkeys(self.shapes)))
        object.__setattr__(self, "methods", tuple(self.methods))
        if self.benchmark not in BENCHMARKS:
            raise ValueError(f"unknown benchmark {self.benchmark!r}; valid benchmarks: "
                             f"{', '.join(BENCHMARKS)}")
        valid = benchmark(self.benchmark).shapes()
        bad = [s for s in self.shapes if s not in valid]
        if bad or not self.shapes:
            raise ValueError(f"unknown shape(s) {', '.join(bad) or '(none given)'}; "
                             f"valid shapes: {', '.join(valid)}")
        bad = [m for m in self.methods if m not in STUDY_METHODS]
        if bad or not self.methods:
            raise ValueError(f"unknown method(s) {', '.join(bad) or '(none given)'}; "
                             f"valid methods: {', '.join(STUDY_METHODS)}")
        for name in ("seeds", "subsample", "n_starts", "jobs"):
            _positive_int(name, getattr(self, name))
        if not (isinstance(self.radius, (int, float)) and 0.0 < self.radius < math.pi):
            raise ValueError(f"radius must be in (0, pi) rad, got {self.radius!r}")
        if self.figures not in FIGURES:
            raise ValueError(f"figures: expected one of {FIGURES}, got {self.figures!r}")
        if not isinstance(self.training, TrainSettings):
            raise ValueError(f"training: expected a models.TrainSettings, got {self.training!r}")
        if self.training.samples_per_demo is not None:
            raise ValueError("training.samples_per_demo must be None: the study subsamples "
                             "the data itself (subsample)")
        for seed in (self.first_seed, self.first_seed + self.seeds - 1):
            self.training.replace(seed=seed)  # TrainSettings says which seeds there are

    def to_dict(self) -> dict:
        """JSON-able: what a worker process is given, and the settings results.md records."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        return {**d, "out": str(self.out), "training": self.training.to_dict(),
                "shapes": list(self.shapes), "methods": list(self.methods)}

    @classmethod
    def from_dict(cls, d: dict) -> Study:
        return cls(**{**d, "training": TrainSettings.from_dict(d["training"])})


# --- one unit of work: a shape and a seed -----------------------------------------------------
def _trained(study: Study, skill, kind: str | None, seed: int, progress: bool):
    """(model, train time in s): the saved model with ``reuse_models``, else trained and saved;
    (None, the reason) where training fails (e.g. a non-invertible chart step).  Kind None:
    the geodesic field, built, not trained (0 s)."""
    if kind is None:
        return geodesic_reference(skill), 0.0
    saved = study.out / "models" / f"{skill.name}_{kind}_s{seed}.rsds"
    if study.reuse_models and saved.exists():
        model = models.load_model(saved)
        return model, float(model.metadata.get("train_time_s", float("nan")))
    try:
        model, seconds = train_model(skill, study.training, progress=progress, method=kind,
                                     seed=seed)
        models.save_model(model, saved)
    except (RuntimeError, ValueError) as exc:
        return None, str(exc)
    return model, seconds


def run_unit(task: dict) -> list[dict]:
    """Train and evaluate every method of the study for one (shape, seed); returns its rows.

    ``task``: {"study": Study.to_dict(), "shape", "seed", "threads", "progress",
    "figures" (bool)}, plain data because it crosses into a worker process."""
    torch.set_num_threads(task["threads"])
    study = Study.from_dict(task["study"])
    bench = benchmark(study.benchmark)
    shape, seed, want_paths = task["shape"], task["seed"], task["figures"]
    skill = bench.load(shape, subsample=study.subsample, radius=study.radius)
    common = dict(epochs=study.training.epochs, subsample=study.subsample, radius=skill.radius)
    trained: dict = {}
    rows, figure_data = [], {}
    for method in study.methods:
        base = trained_kind(method, train_projected=study.train_projected)
        if base not in trained:
            trained[base] = _trained(study, skill, base, seed, task["progress"])
        model, train_time = trained[base]
        if model is None:
            rows.append(report.failed_row(shape, method, seed, error=train_time, **common))
            continue
        shared = base not in (method, None)
        if shared:
            model = as_projected(model)
        start = time.perf_counter()
        row, paths = evaluate_model(model, skill, n_starts=study.n_starts, seed=0,
                                    want_paths=want_paths, start_radius=bench.start_radius(skill))
        history = model.metadata.get("loss_history") or [float("nan")]
        row.update(shape=shape, method=method, seed=seed, train_time_s=train_time,
                   eval_time_s=time.perf_counter() - start, final_loss=float(history[-1]),
                   shared_model=shared, error="", **common)
        rows.append(row)
        if want_paths:
            figure_data[method] = (model, paths)
    if want_paths:
        bench.write_figures(study.out, shape, seed, skill, figure_data)
    return rows


# --- the study -------------------------------------------------------------------------------
def _prepare(out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    (out / "models").mkdir(exist_ok=True)
    return out / "results.csv"


def _tasks(study: Study, done: set) -> list[dict]:
    plain = study.to_dict()
    return [{"shape": s, "seed": seed, "study": plain, "threads": 1, "progress": study.jobs == 1,
             "figures": study.figures == "all" or (study.figures == "first-seed" and seed == 0)}
            for seed in range(study.first_seed, study.first_seed + study.seeds)
            for s in study.shapes if (s, seed) not in done]


def _write_summary(study: Study, rows: list[dict], command: str | None,
                   record: dict | None, wall_s: float) -> None:
    bench = benchmark(study.benchmark)
    report.write_markdown(study.out / "results.md", rows, wall_s=wall_s,
                          command=command or "skills.study.run",
                          settings=study.to_dict() if record is None else record,
                          title=bench.title, unit=bench.distance)
    plot_metrics(rows, study.out / "fig_metrics.png", unit=bench.distance)
    if "rsds" in study.methods and GEODESIC in study.methods:  # issue 15: one panel a shape
        write_panels(study.out / "fig_panels.png", rows, lambda shape: bench.load(
            shape, subsample=study.subsample, radius=study.radius), study.out / "models")


def summarize(study: Study, *, command: str | None = None,
              record: dict | None = None) -> list[dict]:
    """Train nothing: rewrite results.md and fig_metrics.png from results.csv (e.g. after
    concatenating the rows of split runs); returns the rows.  ValueError if there are none."""
    csv_path = _prepare(study.out)
    rows = report.read_rows(csv_path)
    if not rows:
        raise ValueError(f"no rows in {csv_path}")
    _write_summary(study, rows, command, record, 0.0)
    return rows


def run(study: Study, *, command: str | None = None, record: dict | None = None) -> list[dict]:
    """Run the study (progress on stderr) and write its outputs; returns the rows of results.csv.

    ``command`` and ``record``: what results.md states as the command and its settings
    (default: this call and ``study.to_dict()``)."""
    from tqdm import tqdm

    csv_path = _prepare(study.out)
    done = set()
    if study.resume:
        done = {(r["shape"], int(r["seed"])) for r in report.read_rows(csv_path)}
    elif csv_path.exists():
        csv_path.unlink()
    tasks = _tasks(study, done)
    print(f"study {study.benchmark}: {len(tasks)} (shape, seed) units, methods "
          f"{list(study.methods)}, "
          f"{study.training.epochs} epochs, subsample {study.subsample}, {study.jobs} job(s) "
          f"-> {study.out}", file=sys.stderr)
    start = time.perf_counter()
    bar = tqdm(total=len(tasks), desc="shapes x seeds", unit="unit", file=sys.stderr)
    if study.jobs == 1:
        for task in tasks:
            bar.set_postfix_str(f"{task['shape']} seed {task['seed']}")
            report.append_rows(csv_path, run_unit(task))
            bar.update()
    else:
        with process_pool(study.jobs) as pool:
            futures = {pool.submit(run_unit, t): t for t in tasks}
            for fut in as_completed(futures):
                t = futures[fut]
                report.append_rows(csv_path, fut.result())
                bar.set_postfix_str(f"done {t['shape']} seed {t['seed']}")
                bar.update()
    bar.close()
    rows = report.read_rows(csv_path)
    _write_summary(study, rows, command, record, time.perf_counter() - start)
    return rows

