"""The per-tick pose arithmetic of the control loop compiled with numba: the Ruckig reference's
integration and follow window (`sim.reference`), the goal shift both ways (`sim.goal_frame`)
and the goal distances (`sim.goal`), each one call a tick.

Why: each is a handful of quaternion products on 3- and 4-vectors. In Python and numpy every
product, `np.array` and norm costs about a microsecond of dispatch for a few flops, and together
they were some 45 us of a 200 us tick (docs/performance.md, "The simulator's own tick"). The
formulas are those of `sim.quaternion` (the numpy reference: `tests/sim/test_pose_kernel.py`
holds every function here to it), written on scalars in the same order.

Every array argument is C-contiguous float64 of the stated length: numba checks no bounds, so
the Python callers pass what they take through `vector`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .quaternion import _SMALL_ANGLE  # below it Exp and Log use their series


def vector(a, n: int, what: str) -> np.ndarray:
    """``a`` as the C-contiguous float64 (n,) array the functions here take (itself when it is
    one), or ValueError naming ``what``."""
    v = np.ascontiguousarray(a, dtype=np.float64)
    if v.shape != (n,):
        raise ValueError(f"{what} must be {n} values, got shape {v.shape}")
    return v


@njit(inline="always")
def multiply(ax, ay, az, aw, bx, by, bz, bw):
    """The Hamilton product a ⊗ b of two quaternions given by their (x, y, z, w)."""
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


@njit(inline="always")
def rotation_exp(x, y, z):
    """The unit quaternion of the rotation vector (x, y, z) rad
    (`quaternion.from_rotation_vector`)."""
    angle = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - angle * angle / 48.0 if angle < _SMALL_ANGLE else math.sin(0.5 * angle) / angle
    return k * x, k * y, k * z, math.cos(0.5 * angle)


@njit(inline="always")
def rotation_log(x, y, z, w):
    """The rotation vector of the unit quaternion (x, y, z, w), angle in [0, pi]
    (`quaternion.to_rotation_vector`: q and -q give the same vector)."""
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 / max(w, _SMALL_ANGLE) if s < _SMALL_ANGLE else 2.0 * math.atan2(s, w) / s
    return k * x, k * y, k * z


@njit(cache=True)
def clip_twist(twist, max_linear, max_angular):
    """twist (6,) with the norms of its linear and angular halves clipped to the limits."""
    out = twist.copy()
    for start, vmax in ((0, max_linear), (3, max_angular)):
        n = math.sqrt(out[start] ** 2 + out[start + 1] ** 2 + out[start + 2] ** 2)
        if n > vmax:
            scale = vmax / n
            for i in range(start, start + 3):
                out[i] *= scale
    return out


@njit(cache=True)
def integrate(position, orientation, delta):
    """The reference pose moved by Ruckig's step ``delta`` (6,): position + delta[:3] and
    Exp(delta[3:]) ⊗ orientation. New arrays (the old pose may be held elsewhere)."""
    p = np.empty(3)
    for i in range(3):
        p[i] = position[i] + delta[i]
    ex, ey, ez, ew = rotation_exp(delta[3], delta[4], delta[5])
    q = np.empty(4)
    q[0], q[1], q[2], q[3] = multiply(ex, ey, ez, ew, orientation[0], orientation[1],
                                      orientation[2], orientation[3])
    return p, q


@njit(cache=True)
def follow(position, orientation, measured_position, measured_orientation, window_m,
           window_rad):
    """(position, orientation, moved) of `TwistReference.follow`: the reference pose dragged
    to within the windows of the measured one. The inputs themselves where nothing moved."""
    moved = False
    dx = position[0] - measured_position[0]
    dy = position[1] - measured_position[1]
    dz = position[2] - measured_position[2]
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    if n > window_m:
        s = window_m / n
        position = np.empty(3)
        position[0] = measured_position[0] + dx * s
        position[1] = measured_position[1] + dy * s
        position[2] = measured_position[2] + dz * s
        moved = True
    mx, my, mz, mw = measured_orientation[0], measured_orientation[1], \
        measured_orientation[2], measured_orientation[3]
    # the rotation from the measured orientation to the reference, as a rotation vector
    x, y, z, w = multiply(orientation[0], orientation[1], orientation[2], orientation[3],
                          -mx, -my, -mz, mw)
    rx, ry, rz = rotation_log(x, y, z, w)
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a > window_rad:
        s = window_rad / a
        ex, ey, ez, ew = rotation_exp(rx * s, ry * s, rz * s)
        orientation = np.empty(4)
        orientation[0], orientation[1], orientation[2], orientation[3] = multiply(
            ex, ey, ez, ew, mx, my, mz, mw)
        moved = True
    return position, orientation, moved


@njit(cache=True)
def skill_state(position, orientation, offset, r, near):
    """(x' (7,), s) of `GoalFrame.query`: (position + offset, s r ⊗ orientation), with the
    sign s that puts the quaternion on the hemisphere of ``near`` (4,)."""
    qx, qy, qz, qw = multiply(r[0], r[1], r[2], r[3], orientation[0], orientation[1],
                              orientation[2], orientation[3])
    sign = -1.0 if qx * near[0] + qy * near[1] + qz * near[2] + qw * near[3] < 0.0 else 1.0
    state = np.empty(7)
    for i in range(3):
        state[i] = position[i] + offset[i]
    state[3], state[4], state[5], state[6] = sign * qx, sign * qy, sign * qz, sign * qw
    return state, sign


@njit(cache=True)
def world_twist(answer, r_conj, sign, orientation):
    """The world twist (6,) of `SkillQuery.twist`: (v', 2 vec(qdot ⊗ q^*)) with
    qdot = r^* ⊗ (s qdot') for the skill's answer (v', qdot') (7,)."""
    dx, dy, dz, dw = multiply(r_conj[0], r_conj[1], r_conj[2], r_conj[3], sign * answer[3],
                              sign * answer[4], sign * answer[5], sign * answer[6])
    wx, wy, wz, _ = multiply(dx, dy, dz, dw, -orientation[0], -orientation[1],
                             -orientation[2], orientation[3])
    out = np.empty(6)
    out[0], out[1], out[2] = answer[0], answer[1], answer[2]
    out[3], out[4], out[5] = 2.0 * wx, 2.0 * wy, 2.0 * wz
    return out


@njit(cache=True)
def pose_errors(position, orientation, goal):
    """(m, rad) of `goal_errors`: the position distance and the rotation angle between the
    orientation and goal[3:] (either sign)."""
    dx, dy, dz = position[0] - goal[0], position[1] - goal[1], position[2] - goal[2]
    d = abs(orientation[0] * goal[3] + orientation[1] * goal[4] + orientation[2] * goal[5]
            + orientation[3] * goal[6])
    return math.sqrt(dx * dx + dy * dy + dz * dz), 2.0 * math.acos(min(d, 1.0))


def warm_up() -> None:
    """Compile every function now (numba caches them beside this file), as `make install` does."""
    q = np.array([0.0, 0.0, 0.0, 1.0])
    z3, z6 = np.zeros(3), np.zeros(6)
    clip_twist(z6, 1.0, 1.0)
    integrate(z3, q, z6)
    follow(z3, q, z3, q, 0.01, 0.05)
    skill_state(z3, q, z3, q, q)
    world_twist(np.zeros(7), q, 1.0, q)
    pose_errors(z3, q, np.concatenate((z3, q)))
