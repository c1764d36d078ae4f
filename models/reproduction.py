"""How closely a model reproduces demonstrations: the DTW distance (docs/metrics.md) and the
rollouts it is taken on, and the score ``train`` picks its candidates by.

- ``velocity_function``: ``model.velocity`` computed by the compiled path
  (``models.fast.compile_field``) where it supports the model, by the model otherwise.
- ``rollout``: ``models.rollout``'s Exp-map Euler steps with those velocities.
- ``dtwd``: dynamic time warping distance with the geodesic distance as cost, between two
  trajectories resampled to the same length, divided by the length of the warping path.
- ``reproduction_dtwd``: the mean DTWD of a model's rollouts from demonstrations' starts, for
  their durations, to the demonstrations (``train``'s ``candidates``).

Why the compiled path: rollouts are most of an evaluation's time, and the compiled path
computes the same velocities (to 1e-9, tests/models/test_fast.py) several times faster per
state.  (The study's metrics, ``skills.metrics``, use these.)
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from .evaluate import rollout as _euler_rollout
from .fast import compile_field

_AGREE = 1e-7  # largest difference of the compiled path's velocities from the model's (it is
# ~1e-12 in float64: tests/models/test_fast.py); beyond it the torch path is used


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
        warnings.warn(f"rollouts on the torch path: {exc}", RuntimeWarning, stacklevel=2)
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
    """``models.rollout`` with the velocities of ``velocity_function`` (and torch's thread
    setting left as it is)."""
    return _euler_rollout(model, x0, dt, steps, None, velocity=velocity_function(model),
                          keep_path=keep_path)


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


def demo_duration(manifold, x: torch.Tensor, v: torch.Tensor) -> float:
    """A demonstration's duration from its samples alone: the sum over its intervals of their
    geodesic length over the mean of the two speeds (the trapezoid rule for dt = ds / |v|).
    ``train`` gets positions and velocities, not times, and subsampled ones at that."""
    step = manifold.dist(x[:-1], x[1:])
    speed = 0.5 * (v[:-1].norm(dim=-1) + v[1:].norm(dim=-1))
    floor = torch.finfo(x.dtype).eps * (1.0 + speed.max())
    return float((step / speed.clamp_min(floor)).sum())


def reproduction_dtwd(model, demos, *, points: int = 200) -> float:
    """The mean over ``demos`` [(x (T, n), v (T, n))] of the DTWD between a demonstration and
    the model's rollout from its start for its duration (``demo_duration``), in ``points``
    Exp-Euler steps of one common dt (the longest duration / points)."""
    m = model.manifold
    durations = [demo_duration(m, x, v) for x, v in demos]
    dt = max(durations) / points
    starts = torch.stack([x[0] for x, _ in demos]).to(model.dtype)
    paths = rollout(model, starts, dt, points)
    total = 0.0
    for i, ((x, _), t) in enumerate(zip(demos, durations, strict=True)):
        steps = max(1, int(round(t / dt)))
        total += dtwd(m, x.to(model.dtype), paths[: steps + 1, i])
    return total / len(demos)
