"""Pose: a position in metres and a unit quaternion (x, y, z, w), world frame."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from clients.errors import InvalidRequest

UNIT_ATOL = 1e-3  # |‖q‖ - 1| accepted; the quaternion is then normalised

# Orientations as (x, y, z, w) quaternions, world frame.
IDENTITY_ORIENTATION = (0.0, 0.0, 0.0, 1.0)  # no rotation: the hand's z axis points up
HAND_DOWN = (1.0, 0.0, 0.0, 0.0)  # a half turn about x: the hand points down (z axis to -z)


@dataclass(frozen=True)
class Pose:
    """position (3,) m and orientation (4,) unit quaternion (x, y, z, w), world frame.

    The default orientation is :attr:`HAND_DOWN`, ``(1, 0, 0, 0)`` in (x, y, z, w) order: a
    half turn about x, the hand pointing down, as a tabletop skill wants it. It is *not* the
    identity, which is :attr:`IDENTITY_ORIENTATION` ``(0, 0, 0, 1)``.
    """

    IDENTITY_ORIENTATION: ClassVar[tuple[float, float, float, float]] = IDENTITY_ORIENTATION
    HAND_DOWN: ClassVar[tuple[float, float, float, float]] = HAND_DOWN

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = HAND_DOWN

    def __post_init__(self):
        p = np.asarray(self.position, dtype=float).reshape(-1)
        q = np.asarray(self.orientation, dtype=float).reshape(-1)
        if p.shape != (3,) or q.shape != (4,):
            raise InvalidRequest("a pose is 3 position values (m) and 4 quaternion values "
                                 f"(x, y, z, w); got {p.size} and {q.size}")
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            raise InvalidRequest("pose contains NaN or Inf")
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > UNIT_ATOL:
            raise InvalidRequest("orientation must be a unit quaternion (x, y, z, w); "
                                 f"its norm is {n:.6g}")
        object.__setattr__(self, "position", tuple(float(v) for v in p))
        object.__setattr__(self, "orientation", tuple(float(v) for v in q / n))

    @classmethod
    def from_array(cls, x) -> "Pose":
        """From (7,) = (px, py, pz, qx, qy, qz, qw)."""
        a = np.asarray(x, dtype=float).reshape(-1)
        if a.shape != (7,):
            raise InvalidRequest("a pose array has 7 values (px, py, pz, qx, qy, qz, qw), "
                                 f"got {a.size}")
        return cls(tuple(a[:3]), tuple(a[3:]))

    def as_array(self) -> np.ndarray:
        """(7,) = (px, py, pz, qx, qy, qz, qw)."""
        return np.array([*self.position, *self.orientation])


def as_pose(goal) -> Pose:
    """A Pose as it is, or one from 7 values (px, py, pz, qx, qy, qz, qw)."""
    return goal if isinstance(goal, Pose) else Pose.from_array(goal)
