"""The goal checks: where the executor accepts a goal, what a valid pose is, how far one is.

`validate_goal` checks a goal (and a skill's attractor) before an execution starts and at
every `shift_goal`; `goal_errors` is the distance the success test and the feedback report.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _pose_kernel as _kernel

__all__ = ["Workspace", "validate_goal", "goal_errors"]


@dataclass(frozen=True)
class Workspace:
    """Goal positions the executor accepts (world frame, m): a spherical shell around the
    Panda's shoulder (joint 2, 0.333 m above the base) inside its reach, above a floor.
    """

    center: tuple[float, float, float] = (0.0, 0.0, 0.333)
    min_radius: float = 0.25  # m, keeps goals off the base column
    max_radius: float = 0.80  # m, the Panda reaches 0.855 m
    min_z: float = 0.05  # m, above the floor

    def explain(self, position: np.ndarray) -> str | None:
        """None if `position` (3,) m is inside, else the reason."""
        r = float(np.linalg.norm(np.asarray(position) - self.center))
        if r > self.max_radius:
            return f"{r:.3f} m from the shoulder, beyond the reach of {self.max_radius} m"
        if r < self.min_radius:
            return f"{r:.3f} m from the shoulder, closer than {self.min_radius} m"
        if position[2] < self.min_z:
            return f"z = {position[2]:.3f} m, below the floor limit {self.min_z} m"
        return None


_UNIT_ATOL = 1e-3  # |‖q‖ - 1| accepted for a goal quaternion


def validate_goal(pose, workspace: Workspace | None = None, what: str = "goal") -> np.ndarray:
    """The pose as a (7,) float array with a normalised quaternion, or ValueError with the reason.

    Checks: 7 values, all finite, unit quaternion (|‖q‖ - 1| <= 1e-3), position in `workspace`.
    """
    x = np.asarray(pose, dtype=float)
    if x.shape != (7,):
        raise ValueError(f"{what} must be 7 values (px, py, pz, qx, qy, qz, qw), "
                         f"got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what} contains NaN or infinite values: {x.tolist()}")
    n = float(np.linalg.norm(x[3:]))
    if abs(n - 1.0) > _UNIT_ATOL:
        raise ValueError(f"{what} orientation is not a unit quaternion (norm {n:.6g})")
    if workspace is not None:
        why = workspace.explain(x[:3])
        if why is not None:
            raise ValueError(f"{what} position {x[:3].tolist()} is outside the workspace: {why}")
    x[3:] /= n
    return x


def goal_errors(position: np.ndarray, orientation: np.ndarray,
                goal: np.ndarray) -> tuple[float, float]:
    """Distances of the tool pose (position (3,), quaternion (4,)) to `goal` (7,): (m, rad)."""
    return _kernel.pose_errors(_kernel.vector(position, 3, "a tool position"),
                               _kernel.vector(orientation, 4, "a tool quaternion"),
                               _kernel.vector(goal, 7, "a goal"))
