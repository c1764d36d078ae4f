"""Metrics of the LASA-on-S^2 study (exact definitions in docs/metrics.md).

- ``dtwd``: dynamic time warping distance with the geodesic distance as cost, between two
  trajectories resampled to the same length, divided by the length of the warping path.
- ``velocity_mse``: mean squared error of the model's velocities on a demonstration, over
  samples and ambient coordinates.
- ``reproduce``: the Exp-map Euler rollouts from the demonstrations' starts, for their durations.
- ``stability``: the success rate of ``models.success_rate`` (its starts, schedule and
  criterion), optionally with the rollouts for the pictures.
- ``rollout``: ``models.rollout``'s Exp-map Euler steps with the velocities of the compiled
  path (``models.fast.compile_field``) where it supports the model, the torch path otherwise.

``dtw``, ``dtwd``, ``resample``, ``rollout`` and ``velocity_function`` are defined in
``models.reproduction`` (``train`` picks its candidates by the same DTWD) and are part of this
module's surface too.

Pure functions on torch tensors (float64), batched where it helps; no training code here.
"""

from __future__ import annotations

import torch

from models.evaluate import converged, default_schedule
from models.reproduction import dtw, dtwd, resample, rollout, velocity_function

__all__ = ["dtw", "dtwd", "resample", "rollout", "velocity_function", "velocity_mse",
           "reproduce", "max_off_manifold", "stability"]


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
    """The success rate of ``models.success_rate``: its starts, its default schedule and its
    criterion (``models.evaluate.converged``); ``radius`` is its start radius (ignored on
    spheres, the geodesic ball on SPD).  The rollouts are ``rollout``'s (the compiled path
    where supported), so the rate is the one ``success_rate`` gives (tests/skills check it).

    Returns {"success_rate"} and, with keep_paths (for the pictures), {"paths" (T, N, n)
    numpy, "success" (N,) bool numpy}."""
    dt, steps, tol = default_schedule(model)
    g = torch.Generator().manual_seed(seed)
    x0 = model.manifold.random_uniform(n_starts, generator=g, dtype=model.dtype,
                                       center=model.attractor, radius=radius)
    paths = rollout(model, x0, dt, steps, keep_path=keep_paths)
    final = paths[-1] if keep_paths else paths
    ok = converged(model, final, tol)
    out = {"success_rate": float(ok.double().mean())}
    if keep_paths:
        out.update(paths=paths.numpy(), success=ok.numpy())
    return out
