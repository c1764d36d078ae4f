"""The library's checks of demonstrations: shapes, finiteness, on the manifold, one goal.

``validate_demos`` and ``common_goal`` are what ``train`` runs first; the trainer service calls
them too and adds only what is about jobs (limits on sizes, the wire's dtypes).
"""

from __future__ import annotations

import hashlib
from typing import Any, Sequence

import numpy as np
import torch

from .field import frechet_mean
from .manifolds import ON_MANIFOLD_ATOL, Manifold


def _as_array(a: Any, what: str) -> torch.Tensor:
    try:
        return torch.as_tensor(np.asarray(a.detach().cpu() if isinstance(a, torch.Tensor) else a,
                                          dtype=np.float64))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not a numeric array ({exc})") from None


def _check_shapes(i: int, x: torch.Tensor, v: torch.Tensor, manifold: Manifold) -> None:
    n = manifold.ambient_dim
    for name, a in (("positions", x), ("velocities", v)):
        if a.ndim != 2:
            raise ValueError(f"demonstration {i}: {name} must have shape (T, {n}), "
                             f"got {list(a.shape)}")
    if x.shape[0] == 0:
        raise ValueError(f"demonstration {i} is empty")
    if x.shape[1] != n or v.shape[1] != n:
        raise ValueError(f"demonstration {i} has {x.shape[1]} coordinates per sample; "
                         f"{manifold} needs {n}, shape (T, {n}) (wrong dimension)")
    if x.shape[0] != v.shape[0]:
        raise ValueError(f"demonstration {i}: {x.shape[0]} positions but {v.shape[0]} "
                         f"velocities (shapes do not match)")
    if x.shape[0] < 2:
        raise ValueError(f"demonstration {i} has a single sample; at least 2 are needed")
    for name, a in (("positions", x), ("velocities", v)):
        bad = ~torch.isfinite(a).all(dim=1)
        if bad.any():
            raise ValueError(f"demonstration {i}: {name} contain NaN or Inf "
                             f"(sample {int(bad.nonzero()[0])})")


def validate_demos(demos: Any, manifold: Manifold, *, atol: float = ON_MANIFOLD_ATOL,
                   project_velocities: bool = False):
    """[(positions (T, n), velocities (T, n))] -> the same as float64 tensors, positions
    projected on the manifold and velocities on its tangent spaces; ValueError says why not.

    project_velocities: keep the tangent part of velocities that are not tangent instead of
    refusing them (velocities from finite differences of positions leave a sphere's tangent
    space by about |v|^2 dt / 2, far above ``atol``)."""
    if isinstance(demos, (str, bytes)) or not isinstance(demos, Sequence) or len(demos) == 0:
        raise ValueError("no demonstrations: demos must be a non-empty list of "
                         "(positions, velocities) pairs")
    out = []
    for i, demo in enumerate(demos):
        if not isinstance(demo, (tuple, list)) or len(demo) != 2:
            raise ValueError(f"demonstration {i}: expected a (positions, velocities) pair")
        x = _as_array(demo[0], f"demonstration {i} positions")
        v = _as_array(demo[1], f"demonstration {i} velocities")
        _check_shapes(i, x, v, manifold)
        reason = manifold.check_point(x, atol=atol)
        if reason:
            raise ValueError(f"demonstration {i} is off the manifold {manifold}: {reason}")
        x = manifold.projx(x)
        reason = None if project_velocities else manifold.check_tangent(x, v, atol=atol)
        if reason:
            raise ValueError(f"demonstration {i}: velocities are not tangent to {manifold}: "
                             f"{reason}")
        out.append((x, manifold.proju(x, v)))
    return out


def common_goal(manifold: Manifold, demos, goal_tol: float | None = None):
    """(goal, extent): the Karcher mean of the demonstrations' ends and the largest distance of
    a sample from it.  ValueError if an end is further than ``goal_tol`` (default 2% of the
    extent) from the goal.  ``demos`` as ``validate_demos`` returns them."""
    ends = torch.stack([x[-1] for x, _ in demos])
    goal = frechet_mean(manifold, ends, ends[0])
    spread = manifold.dist(ends, goal.expand_as(ends))
    if not torch.isfinite(spread).all():
        raise ValueError("inconsistent goals: the demonstrations' ends have no common mean on "
                         "the manifold")
    extent = max(manifold.dist(x, goal.expand_as(x)).max().item() for x, _ in demos)
    tol = goal_tol if goal_tol is not None else 0.02 * extent + 1e-9
    worst = int(spread.argmax())
    if spread[worst] > tol:
        raise ValueError(f"inconsistent goals: demonstration {worst} ends "
                         f"{spread[worst].item():.3g} from the common goal (tolerance "
                         f"{tol:.3g}); shift the demonstrations to a common target first")
    return goal, extent


def data_hash(demos) -> str:
    """SHA-256 of the demonstrations' float64 bytes (the metadata's record of the data)."""
    h = hashlib.sha256()
    for x, v in demos:
        h.update(x.to(torch.float64).numpy().tobytes())
        h.update(v.to(torch.float64).numpy().tobytes())
    return h.hexdigest()


def subsample(demos, samples_per_demo: int | None):
    """Each demonstration evenly subsampled to at most ``samples_per_demo`` (None: all)."""
    if not samples_per_demo:
        return demos
    picked = []
    for x, v in demos:
        idx = torch.linspace(0, x.shape[0] - 1, min(samples_per_demo, x.shape[0])).round()
        idx = idx.long().unique()
        picked.append((x[idx], v[idx]))
    return picked
