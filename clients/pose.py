"""Pose: a position in metres and a unit quaternion (x, y, z, w), world frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clients.errors import InvalidRequest

UNIT_ATOL = 1e-3  # |‖q‖ - 1| accepted; the quaternion is then normalised


@dataclass(frozen=True)
class Pose:
    """position (3,) m and orientation (4,) unit quaternion (x, y, z, w), world frame."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        p = np.asarray(self.position, dtype=float).reshape(-1)
        q = np.asarray(self.orientation, dtype=float).reshape(-1)
        if p.shape != (3,) or q.shape != (4,):
            raise InvalidRequest(f"a pose is 3 position values (m) and 4 quaternion values (x, y, z, w); got {p.size} and {q.size}")
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            raise InvalidRequest("pose contains NaN or Inf")
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > UNIT_ATOL:
            raise InvalidRequest(f"orientation must be a unit quaternion (x, y, z, w); its norm is {n:.6g}")
        object.__setattr__(self, "position", tuple(float(v) for v in p))
        object.__setattr__(self, "orientation", tuple(float(v) for v in q / n))

    @classmethod
    def from_array(cls, x) -> "Pose":
        """From (7,) = (px, py, pz, qx, qy, qz, qw)."""
        a = np.asarray(x, dtype=float).reshape(-1)
        if a.shape != (7,):
            raise InvalidRequest(f"a pose array has 7 values (px, py, pz, qx, qy, qz, qw), got {a.size}")
        return cls(tuple(a[:3]), tuple(a[3:]))

    def as_array(self) -> np.ndarray:
        return np.array([*self.position, *self.orientation])

    def translated(self, dx, dy=0.0, dz=0.0) -> "Pose":
        p = np.asarray(self.position) + np.asarray([dx, dy, dz], dtype=float)
        return Pose(tuple(p), self.orientation)


def as_pose(goal) -> Pose:
    return goal if isinstance(goal, Pose) else Pose.from_array(goal)
