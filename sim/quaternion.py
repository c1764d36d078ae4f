"""Unit quaternions in (x, y, z, w) order, as in PyBullet and ROS. Pure numpy.

Every function takes arrays whose last axis is the quaternion (4) or vector (3) axis and
broadcasts over the leading axes. Angular velocities are in the world frame (rad/s), the
rotation that q stands for maps tool-frame vectors to world-frame vectors.

The S^3 velocity <-> angular velocity pair (world frame):

    omega = 2 * vec(qdot ⊗ q^*)        qdot = 0.5 * (omega, 0) ⊗ q
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "multiply",
    "conjugate",
    "normalize",
    "flip_to_hemisphere",
    "rotate",
    "from_rotation_vector",
    "to_rotation_vector",
    "integrate",
    "angle_between",
    "angular_velocity_from_qdot",
    "qdot_from_angular_velocity",
    "to_matrix",
    "from_matrix",
    "IDENTITY",
]

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])

# Below this angle (rad) the exp/log maps use their Taylor series instead of sin(t)/t.
_SMALL_ANGLE = 1e-8


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b, shapes (..., 4)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == 1 and b.ndim == 1:  # the control loop's case: scalar maths is ~10x faster
        ax, ay, az, aw = a.tolist()
        bx, by, bz, bw = b.tolist()
        return np.array((aw * bx + ax * bw + ay * bz - az * by,
                         aw * by - ax * bz + ay * bw + az * bx,
                         aw * bz + ax * by - ay * bx + az * bw,
                         aw * bw - ax * bx - ay * by - az * bz))
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    """q^* = (-x, -y, -z, w); the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def normalize(q: np.ndarray) -> np.ndarray:
    """q / |q| (no guard: a zero quaternion gives NaN, which callers validate against)."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def flip_to_hemisphere(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """q, or -q where dot(q, ref) < 0: the same rotation, on ref's hemisphere of S^3."""
    q = np.asarray(q, dtype=float)
    sign = np.where(np.sum(q * ref, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    return q * sign


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(q) v for unit q (..., 4) and vectors v (..., 3)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def from_rotation_vector(v: np.ndarray) -> np.ndarray:
    """Exp map of SO(3) as a unit quaternion: axis-angle vector v (..., 3) in rad -> (..., 4)."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        x, y, z = v.tolist()
        angle = math.sqrt(x * x + y * y + z * z)
        k = 0.5 - angle * angle / 48.0 if angle < _SMALL_ANGLE else math.sin(0.5 * angle) / angle
        return np.array((k * x, k * y, k * z, math.cos(0.5 * angle)))
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    small = angle < _SMALL_ANGLE
    # sin(a/2)/a, with its series 1/2 - a^2/48 near zero (no division by zero).
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle * angle / 48.0, np.sin(half) / safe)
    return np.concatenate((k * v, np.cos(half)), axis=-1)


def to_rotation_vector(q: np.ndarray) -> np.ndarray:
    """Log map of SO(3): unit quaternion (..., 4) -> axis-angle vector (..., 3), angle in [0, pi].

    q and -q give the same vector (the shorter rotation is taken).
    """
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        x, y, z, w = q.tolist()
        if w < 0.0:
            x, y, z, w = -x, -y, -z, -w
        s = math.sqrt(x * x + y * y + z * z)
        k = 2.0 / max(w, _SMALL_ANGLE) if s < _SMALL_ANGLE else 2.0 * math.atan2(s, w) / s
        return np.array((k * x, k * y, k * z))
    q = q * np.where(q[..., 3:] < 0.0, -1.0, 1.0)
    u = q[..., :3]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:])
    small = s < _SMALL_ANGLE
    safe = np.where(small, 1.0, s)
    k = np.where(small, 2.0 / np.maximum(q[..., 3:], _SMALL_ANGLE), angle / safe)
    return k * u


def integrate(q: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """q turned by world-frame angular velocity omega (rad/s) for dt (s): Exp(omega dt) ⊗ q."""
    return multiply(from_rotation_vector(np.asarray(omega, dtype=float) * dt), q)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) between the rotations a and b (sign of either ignored)."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 1 and np.ndim(b) == 1:
        return 2.0 * math.acos(min(abs(float(a @ b)), 1.0))
    d = np.abs(np.sum(a * b, axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def angular_velocity_from_qdot(q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """World-frame angular velocity (rad/s) of unit q moving with qdot: 2 vec(qdot ⊗ q^*).

    A component of qdot along q (off the tangent space of S^3) does not contribute.
    """
    return 2.0 * multiply(qdot, conjugate(q))[..., :3]


def qdot_from_angular_velocity(q: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Quaternion derivative (tangent to S^3 at q) for world-frame omega: 0.5 (omega, 0) ⊗ q."""
    omega = np.asarray(omega, dtype=float)
    zero = np.zeros(omega.shape[:-1] + (1,))
    return 0.5 * multiply(np.concatenate((omega, zero), axis=-1), q)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternion q (..., 4)."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)), -1),
            np.stack((2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)), -1),
            np.stack((2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)), -1),
        ),
        axis=-2,
    )


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4), w >= 0, of rotation matrix m (..., 3, 3) (Shepperd's method)."""
    m = np.asarray(m, dtype=float)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # Candidates 4x^2, 4y^2, 4z^2, 4w^2; take the largest for a well-conditioned square root.
    cands = np.stack(
        (
            1 + 2 * m[..., 0, 0] - tr,
            1 + 2 * m[..., 1, 1] - tr,
            1 + 2 * m[..., 2, 2] - tr,
            1 + tr,
        ),
        axis=-1,
    )
    i = np.argmax(cands, axis=-1)
    r = np.sqrt(np.maximum(np.take_along_axis(cands, i[..., None], -1)[..., 0], 0.0))
    s = 0.5 / r
    m01p, m01m = m[..., 0, 1] + m[..., 1, 0], m[..., 2, 1] - m[..., 1, 2]
    m02p, m02m = m[..., 0, 2] + m[..., 2, 0], m[..., 0, 2] - m[..., 2, 0]
    m12p, m12m = m[..., 1, 2] + m[..., 2, 1], m[..., 1, 0] - m[..., 0, 1]
    options = np.stack(
        (
            np.stack((0.5 * r, m01p * s, m02p * s, m01m * s), -1),
            np.stack((m01p * s, 0.5 * r, m12p * s, m02m * s), -1),
            np.stack((m02p * s, m12p * s, 0.5 * r, m12m * s), -1),
            np.stack((m01m * s, m02m * s, m12m * s, 0.5 * r), -1),
        ),
        axis=-2,
    )
    q = np.take_along_axis(options, i[..., None, None], -2)[..., 0, :]
    return q * np.where(q[..., 3:] < 0.0, -1.0, 1.0)
