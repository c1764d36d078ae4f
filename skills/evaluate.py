"""One trained model on one LASA skill: how the study trains it and what it measures.

- ``STUDY_METHODS``: the model kinds and ``GEODESIC``, the no-learning reference (RSDS with
  the identity diffeomorphism, ``geodesic_reference``).
- ``trained_kind``: which trained model a method uses (Projected EuclideanFlow is the
  EuclideanFlow model, projected: the paper's appendix F; the geodesic field none).
- ``train_model``: ``models.train`` on a skill's training demonstrations, timed.
- ``as_projected``: the Projected EuclideanFlow view of a trained EuclideanFlow model.
- ``evaluate_model``: the metrics of docs/metrics.md, and the paths the figures need.

The study over shapes and seeds is ``skills.study``; its report ``skills.report``.
"""

from __future__ import annotations

import copy
import math
import time

import torch

import models

from . import metrics

REPRO_DT = 0.02  # s, Exp-Euler step of the reproductions from the demonstrations' starts
RANDOM_STARTS_PER_DEMO = 3  # figure: black reproductions from random points near each start
RANDOM_START_RADIUS = 0.05  # rad, geodesic distance of those points from the start

GEODESIC = "geodesic"  # the no-learning reference row of every table
STUDY_METHODS = (*models.MODEL_KINDS, GEODESIC)


def trained_kind(method: str, *, train_projected: bool = False) -> str | None:
    """The kind of the trained model that ``method`` evaluates: Projected EuclideanFlow shares
    the EuclideanFlow model unless it is trained on its own (``train_projected``); the
    geodesic field is not trained (None)."""
    if method not in STUDY_METHODS:
        raise ValueError(f"unknown method {method!r}; valid methods: {STUDY_METHODS}")
    if method == GEODESIC:
        return None
    if method == "projected_euclidean_flow" and not train_projected:
        return "euclidean_flow"
    return method


def train_model(skill, settings: models.TrainSettings, *, progress: bool = False, **overrides):
    """``models.train`` on ``skill.train_demos``: (model, wall time in s).  ``overrides`` are
    TrainSettings fields (the study sets ``method`` and ``seed`` per model)."""
    start = time.perf_counter()
    model = models.train(skill.train_demos, skill.manifold, settings, progress=progress,
                         **overrides)
    return model, time.perf_counter() - start


def geodesic_reference(skill):
    """The geodesic field toward the skill's goal (``models.RSDS.geodesic``: psi = identity,
    constant magnitude) with the far-field speed and goal radius that training gives RSDS by
    default: the median demonstrated speed and 5% of the largest distance of a training sample
    from the goal (``models.training``'s rules for ``speed`` and ``goal_radius`` = None)."""
    m = skill.manifold
    speeds = torch.cat([v for _, v in skill.train_demos]).norm(dim=-1)
    moving = speeds[speeds > 1e-9 * speeds.max().clamp_min(1e-300)]
    extent = max(m.dist(x, skill.goal.expand_as(x)).max().item() for x, _ in skill.train_demos)
    model = models.RSDS.geodesic(m, skill.goal, speed=float(moving.median()),
                                 goal_radius=0.05 * extent, dtype=skill.goal.dtype)
    model.metadata.update(train_time_s=0.0, loss_history=[float("nan")])
    return model


def as_projected(model):
    """The Projected EuclideanFlow view of a trained EuclideanFlow model (same weights)."""
    if model.kind != "euclidean_flow":
        raise ValueError(f"only a EuclideanFlow model has a projected view, not {model.kind!r}")
    projected = copy.deepcopy(model)
    projected.projected = True
    return projected


def _steps(t) -> int:
    return int(math.ceil(float(t[-1] - t[0]) / REPRO_DT))


def _random_starts(m, starts: torch.Tensor, seed: int) -> torch.Tensor:
    """The figure's black rollouts: random points near each start (RANDOM_STARTS_PER_DEMO)."""
    gen = torch.Generator().manual_seed(1000 + seed)
    centre = starts.repeat_interleave(RANDOM_STARTS_PER_DEMO, dim=0)
    u = m.proju(centre, torch.randn(centre.shape, generator=gen, dtype=centre.dtype))
    u = RANDOM_START_RADIUS * u / u.norm(dim=-1, keepdim=True)
    return m.expmap(centre, u)


def evaluate_model(model, skill, *, n_starts: int = 1000, seed: int = 0,
                   want_paths: bool = False, start_radius: float = 1.0) -> tuple[dict, dict]:
    """Metrics of one trained model on one skill (docs/metrics.md), and, with want_paths,
    the paths the figures need: reproductions and the stability rollouts.  ``start_radius``:
    geodesic radius of the success rate's starts around the goal where the manifold is not
    compact (SPD; spheres draw uniform starts)."""
    m = skill.manifold
    row: dict = {}
    paths: dict = {}
    starts = torch.stack([x[0] for x, _ in skill.demos])
    steps = [_steps(t) for t in skill.times]
    n_demo = len(steps)
    if want_paths:  # in the same batch as the reproductions
        starts = torch.cat([starts, _random_starts(m, starts, seed)])
        steps = steps + [k for k in steps for _ in range(RANDOM_STARTS_PER_DEMO)]
    rollouts = metrics.reproduce(model, starts, REPRO_DT, steps)
    repros = rollouts[:n_demo]
    test_x, test_v = skill.test_demo
    row["dtwd"] = metrics.dtwd(m, test_x, repros[-1])
    row["dtwd_train"] = float(sum(metrics.dtwd(m, x, r) for (x, _), r in
                                  zip(skill.train_demos, repros[:-1], strict=True))
                              / len(skill.train_demos))
    row["velocity_mse"] = metrics.velocity_mse(model, test_x, test_v)
    xs = torch.cat([x for x, _ in skill.train_demos])
    vs = torch.cat([v for _, v in skill.train_demos])
    row["velocity_mse_train"] = metrics.velocity_mse(model, xs, vs)
    row["off_manifold"] = max(metrics.max_off_manifold(m, r) for r in repros)
    stab = metrics.stability(model, n_starts=n_starts, seed=seed, keep_paths=want_paths,
                             radius=start_radius)
    row["success_rate"] = 100.0 * stab["success_rate"]
    if want_paths:
        paths["repro"] = [r.numpy() for r in repros]
        paths["random"] = [r.numpy() for r in rollouts[n_demo:]]
        paths["stability"] = stab
    return row, paths
