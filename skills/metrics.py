"""Metrics of the LASA-on-S^2 study (exact definitions in docs/metrics.md).

- ``dtwd``: dynamic time warping distance with the geodesic distance as cost, between two
  trajectories resampled to the same length, divided by the length of the warping path.
- ``velocity_mse``: mean squared error of the model's velocities on a demonstration, over
  samples and ambient coordinates.
- ``reproduce``: the Exp-map Euler rollouts from the demonstrations' starts, for their durations.
- ``stability``: ``models.success_rate`` (1000 uniform starts on S^2, fixed seed), optionally
  with the rollouts for the pictures.

Pure functions on torch tensors (float64), batched where it helps; no training code here.
"""

from __future__ import annotations

import numpy as np
import torch

from models.evaluate import converged, default_schedule, rollout, success_rate


def resample(manifold, path: torch.Tensor, length: int) -> torch.Tensor:
    """``length`` points uniform in the sample index of ``path`` (T, n), by geodesic
    interpolation between neighbours: Exp_{x_i}(a Log_{x_i}(x_{i+1})).  (length, n)."""
    if length < 2:
        raise ValueError(f"length must be at least 2, got {length}")
    t = path.shape[0]
    if t == 1:
        return path.expand(length, -1).clone()
    s = torch.linspace(0.0, t - 1, length, dtype=path.dtype)
    i = s.floor().long().clamp(max=t - 2)
    a = (s - i).unsqueeze(-1)
    x, y = path[i], path[i + 1]
    return manifold.expmap(x, a * manifold.logmap(x, y))


def dtw(cost: np.ndarray) -> tuple[float, int]:
    """Dynamic time warping on a cost matrix (A, B): (minimal total cost, warping path length).

    Steps (1, 0), (0, 1), (1, 1); the path runs from (0, 0) to (A-1, B-1).  Among paths of
    equal cost the shortest one is taken (fewest pairs)."""
    a, b = cost.shape
    acc = np.full((a + 1, b + 1), np.inf)
    steps = np.zeros((a + 1, b + 1), dtype=np.int64)
    acc[0, 0] = 0.0
    for i in range(1, a + 1):
        row_cost = cost[i - 1]
        for j in range(1, b + 1):
            # candidates: diagonal, up, left (diagonal first so it wins ties: fewer pairs)
            best, n = acc[i - 1, j - 1], steps[i - 1, j - 1]
            if acc[i - 1, j] < best or (acc[i - 1, j] == best and steps[i - 1, j] < n):
                best, n = acc[i - 1, j], steps[i - 1, j]
            if acc[i, j - 1] < best or (acc[i, j - 1] == best and steps[i, j - 1] < n):
                best, n = acc[i, j - 1], steps[i, j - 1]
            acc[i, j] = best + row_cost[j - 1]
            steps[i, j] = n + 1
    return float(acc[a, b]), int(steps[a, b])


def dtwd(manifold, demo: torch.Tensor, repro: torch.Tensor, *, length: int = 100) -> float:
    """DTWD (rad on S^2) between a demonstration (T, n) and a reproduction (T', n).

    Both are resampled to ``length`` points (``resample``); the cost of a pair is
    ``manifold.dist``; the result is the minimal total cost divided by the warping path
    length, so a reproduction that runs at geodesic distance d beside the demonstration
    scores d, and a trajectory against itself 0.  Points off the manifold (a Euclidean
    baseline's rollout) are first projected onto it (``projx``); their drift is reported
    separately (``max_off_manifold``)."""
    a = resample(manifold, manifold.projx(demo), length)
    b = resample(manifold, manifold.projx(repro), length)
    cost = manifold.dist(a.unsqueeze(1), b.unsqueeze(0))
    total, steps = dtw(cost.detach().cpu().numpy().astype(np.float64))
    return total / steps


def velocity_mse(model, positions: torch.Tensor, velocities: torch.Tensor) -> float:
    """mean over samples t and ambient coordinates i of (model.velocity(x_t)_i - v_t,i)^2,
    in (rad/s)^2 on S^2 (the model's own output: tangent for RSDS and Projected
    EuclideanFlow, ambient for EuclideanFlow)."""
    with torch.no_grad():
        pred = model.velocity(positions)
    return float(((pred - velocities) ** 2).mean())


def reproduce(model, starts: torch.Tensor, dt: float, steps: list[int]) -> list[torch.Tensor]:
    """The model's Exp-map Euler rollouts (``models.rollout``) from ``starts`` (N, n), one batch,
    the i-th cut after ``steps[i]`` steps: a list of (steps[i] + 1, n)."""
    with torch.no_grad():
        paths = rollout(model, starts, dt, max(steps))
    return [paths[: k + 1, i] for i, k in enumerate(steps)]


def max_off_manifold(manifold, path: torch.Tensor) -> float:
    """Largest ambient distance of a path's points from the manifold (0 for points on it)."""
    return float((path - manifold.projx(path)).norm(dim=-1).max())


def stability(model, *, n_starts: int = 1000, seed: int = 0, keep_paths: bool = False,
              radius: float = 1.0) -> dict:
    """The success rate of ``models.success_rate`` (its starts, schedule and criterion;
    ``radius`` is its start radius: ignored on spheres, the geodesic ball on SPD).

    With keep_paths the rollouts are kept for the pictures: then the same starts are integrated
    by ``models.rollout`` with ``models``' default schedule and judged by the same criterion
    (``models.evaluate.converged``), so the rate is the one ``success_rate`` gives (tests/skills
    check it) and the 1000 rollouts are computed once.  Returns {"success_rate"} and, with
    keep_paths, {"paths" (T, N, n) numpy, "success" (N,) bool numpy}."""
    if not keep_paths:
        return {"success_rate": float(success_rate(model, n_starts=n_starts, seed=seed,
                                                   radius=radius))}
    dt, steps, tol = default_schedule(model)
    g = torch.Generator().manual_seed(seed)
    x0 = model.manifold.random_uniform(n_starts, generator=g, dtype=model.dtype,
                                       center=model.attractor, radius=radius)
    paths = rollout(model, x0, dt, steps)
    ok = converged(model, paths[-1], tol)
    return {"success_rate": float(ok.double().mean()), "paths": paths.numpy(),
            "success": ok.numpy()}
