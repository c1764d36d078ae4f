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

Why the compiled path: the rollouts of the success rate (1000 starts, ~650 steps) and the
reproductions were most of the study's time (docs/results.md), and the compiled path computes
the same velocities (to 1e-9, tests/models/test_fast.py) several times faster per state.

Pure functions on torch tensors (float64), batched where it helps; no training code here.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from models.evaluate import converged, default_schedule
from models.fast import compile_field

_AGREE = 1e-7  # largest difference of the compiled path's velocities from the model's (it is
# ~1e-12 in float64: tests/models/test_fast.py); beyond it the study uses the torch path


def velocity_function(model):
    """``model.velocity`` as a torch (N, n) -> (N, n) function, computed by the compiled path
    where ``compile_field`` supports the model (RSDS and EuclideanFlow on spheres, Euclidean
    spaces, SPD(n) and products), by the model otherwise (another class or solver).  Non-finite
    states (a rollout that has already failed) get NaN velocities, as on the torch path; a
    batch that the compiled path refuses (a singular D psi) is computed by the torch path.
    The compiled path is first checked against the model on 4 states: where it disagrees
    (say, kernels that read the flow's output otherwise than ``output_tangent_jvp``) the
    torch path is used, with a warning."""
    try:
        fast = compile_field(model)
        probe = model.manifold.random_uniform(4, generator=torch.Generator().manual_seed(0),
                                              dtype=model.dtype, center=model.attractor,
                                              radius=0.5)
        with torch.no_grad():
            gap = np.abs(fast.velocity(probe.numpy()) - model.velocity(probe).numpy()).max()
        if not gap <= _AGREE:  # the two paths must compute the same field
            raise ValueError(f"the compiled path differs from the model by {gap:.3g}")
    except ValueError as exc:  # said once per reason and process (warnings' registry)
        warnings.warn(f"study rollouts on the torch path: {exc}", RuntimeWarning, stacklevel=2)
        return model.velocity

    def velocity(x: torch.Tensor) -> torch.Tensor:
        xs = x.detach().cpu().numpy().astype(np.float64)
        ok = np.isfinite(xs).all(-1)
        out = np.full_like(xs, np.nan)
        try:
            out[ok] = fast.velocity(np.ascontiguousarray(xs[ok]))
        except np.linalg.LinAlgError:
            return model.velocity(x)
        return torch.from_numpy(out).to(x.dtype)

    return velocity


def rollout(model, x0: torch.Tensor, dt: float, steps: int, *,
            keep_path: bool = True) -> torch.Tensor:
    """``models.rollout`` (x0 (N, n) -> (steps + 1, N, n), Exp of ``model.rollout_manifold``,
    then projx) with the velocities of ``velocity_function``; only the final states (N, n)
    without ``keep_path``."""
    m = model.rollout_manifold
    velocity = velocity_function(model)
    x = torch.as_tensor(x0).to(model.dtype)
    out = [x]
    with torch.no_grad():
        for _ in range(steps):
            x = m.projx(m.expmap(x, dt * velocity(x)))
            if keep_path:
                out.append(x)
    return torch.stack(out) if keep_path else x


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
