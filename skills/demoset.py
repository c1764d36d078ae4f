"""What the LASA and R-LASA loaders share: a shape's demonstrations split into training and
test, velocities from Log maps, and the checks of the split's arguments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

Demo = tuple[torch.Tensor, torch.Tensor]  # positions (T, n) on the manifold, velocities (T, n)


@dataclass
class DemoSet:
    """One shape's demonstrations on ``manifold``, ready for ``models.train``.

    ``train_demos`` and ``test_demo`` are (positions (T, n), velocities (T, n)) pairs,
    positions on the manifold in its ambient coordinates, velocities tangent at them (manifold
    units per second); ``times`` (T,) in s per demonstration (train ones first, the test one
    last); ``goal`` (n,) is the common end of every demonstration; ``radius`` the geodesic
    distance of the shape's farthest sample from the goal.
    """

    name: str
    manifold: object
    goal: torch.Tensor
    train_demos: list[Demo]
    test_demo: Demo
    times: list[torch.Tensor]
    radius: float
    subsample: int
    held_out: int

    @property
    def demos(self) -> list[Demo]:
        """All demonstrations, the training ones first and the held-out one last."""
        return [*self.train_demos, self.test_demo]


def log_velocities(manifold, positions: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """v_t = Log_{x_t}(x_{t+1}) / (t_{t+1} - t_t) for t < T - 1, and v_{T-1} = 0 (the goal).

    Tangent at each sample by construction, unlike finite differences in the ambient space."""
    v = torch.zeros_like(positions)
    dt = (times[1:] - times[:-1]).unsqueeze(-1)
    v[:-1] = manifold.logmap(positions[:-1], positions[1:]) / dt
    return v


def sign_continuous(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (T, 4), each negated where it lies off its predecessor's hemisphere:
    the same rotations as a path on S^3 without antipodal jumps."""
    q = np.array(q, dtype=float)
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0.0:
            q[i] *= -1.0
    return q


def on_goal_hemisphere(q: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The whole path of quaternions (T, 4) negated if its end is off ``goal``'s hemisphere."""
    return -np.asarray(q) if q[-1] @ goal < 0 else np.array(q)


def subsample_indices(length: int, every: int) -> np.ndarray:
    """Every ``every``-th index of range(length), always including the last one."""
    idx = np.arange(0, length, every)
    if idx[-1] != length - 1:
        idx = np.append(idx, length - 1)
    return idx


def check_subsample(subsample) -> int:
    if isinstance(subsample, bool) or not isinstance(subsample, int) or subsample < 1:
        raise ValueError(f"subsample must be a positive integer, got {subsample!r}")
    return subsample


def held_out_last(n_demos: int, held_out) -> list[int]:
    """The order of the demonstrations: the training ones, then the held-out one; ValueError
    if ``held_out`` is not one of the ``n_demos`` indices."""
    if isinstance(held_out, bool) or not isinstance(held_out, int) or not 0 <= held_out < n_demos:
        raise ValueError(f"held_out must be an index in [0, {n_demos - 1}], got {held_out!r}")
    return [i for i in range(n_demos) if i != held_out] + [held_out]
