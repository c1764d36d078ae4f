"""One trained model on one LASA skill: how the study trains it and what it measures.

- ``trained_kind``: which trained model a method uses (Projected EuclideanFlow is the
  EuclideanFlow model, projected: the paper's appendix F).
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


def trained_kind(method: str, *, train_projected: bool = False) -> str:
    """The kind of the trained model that ``method`` evaluates: Projected EuclideanFlow shares
    the EuclideanFlow model unless it is trained on its own (``train_projected``)."""
    if method not in models.MODEL_KINDS:
        raise ValueError(f"unknown method {method!r}; valid methods: {models.MODEL_KINDS}")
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
                   want_paths: bool = False) -> tuple[dict, dict]:
    """Metrics of one trained model on one skill (docs/metrics.md), and, with want_paths,
    the paths the figures need: reproductions and the stability rollouts."""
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
    stab = metrics.stability(model, n_starts=n_starts, seed=seed, keep_paths=want_paths)
    row["success_rate"] = 100.0 * stab["success_rate"]
    if want_paths:
        paths["repro"] = [r.numpy() for r in repros]
        paths["random"] = [r.numpy() for r in rollouts[n_demo:]]
        paths["stability"] = stab
    return row, paths
