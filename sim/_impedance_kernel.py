"""The impedance law of `sim.impedance` compiled with numba: one call a tick in place of some
forty numpy operations.

Why: those operations work on 6- and 7-vectors and 6 x 7 matrices. Each costs
about a microsecond of dispatch and allocation for a few dozen flops, so the law took 54-96 us
a tick (13-16 us here), more than the physics step (docs/performance.md, "The simulator's own
tick"). Here the same formulas run as plain loops. The eigendecomposition stays LAPACK's
`dsyevd` (numba's `eigh`, as before); the two SPD solves are Cholesky factorisations written
out (7 x 7 and 6 x 6), with LAPACK's general solve where a matrix is not numerically positive
definite.
`tests/sim/test_impedance.py` checks it against the formulas in numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._pose_kernel import multiply, rotation_log


@njit(cache=True)
def _cholesky_solve(a, b, out):
    """out = a^-1 b for a symmetric positive definite a (n x n), b (n x m); False if a is not
    numerically positive definite (the caller then solves it another way)."""
    n, m = b.shape
    low = np.zeros((n, n))
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        low[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            low[i, j] = s / d
    for c in range(m):
        for i in range(n):  # forward: L y = b
            s = b[i, c]
            for k in range(i):
                s -= low[i, k] * out[k, c]
            out[i, c] = s / low[i, i]
        for i in range(n - 1, -1, -1):  # back: L^T x = y
            s = out[i, c]
            for k in range(i + 1, n):
                s -= low[k, i] * out[k, c]
            out[i, c] = s / low[i, i]
    return True


@njit(cache=True)
def _spd_solve(a, b):
    out = np.empty(b.shape)
    if not _cholesky_solve(a, b, out):
        out[:, :] = np.linalg.solve(a, b)
    return out


@njit(cache=True)
def _product_plus_eps(a, b, eps):
    """a b + eps I for a (n x m), b (m x n)."""
    n, m = a.shape
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(m):
                s += a[i, k] * b[k, j]
            out[i, j] = s
        out[i, i] += eps
    return out


@njit(cache=True)
def _rotation_error(q, r, out):
    """out[3:6] = Log(q ⊗ r^*), the world-frame rotation vector from r to q (sim.quaternion)."""
    x, y, z, w = multiply(q[0], q[1], q[2], q[3], -r[0], -r[1], -r[2], r[3])
    out[3], out[4], out[5] = rotation_log(x, y, z, w)


@njit(cache=True)
def law(error, tool_position, tool_orientation, ref_position, ref_orientation, jac, mass,
        tool_twist, ref_twist, ref_acceleration, use_acceleration, stiffness, sqrt_stiffness,
        damping_ratio, nullspace_stiffness, nullspace_damping, nullspace_regulariser, home,
        joints, joint_velocities, bias):
    """The torque law (7,) of `CartesianImpedance.law`; the pose error goes into ``error`` (6,).
    Every array C-contiguous float64 (the caller's `_contiguous`: one layout, one compile).
    Each line names the formula of sim/impedance.py it computes."""
    n6, n7 = jac.shape
    for i in range(3):
        error[i] = tool_position[i] - ref_position[i]
    _rotation_error(tool_orientation, ref_orientation, error)
    jt = np.ascontiguousarray(jac.T)
    x = _spd_solve(mass, jt)  # M^-1 J^T
    lam_inv = _product_plus_eps(jac, x, nullspace_regulariser)  # J M^-1 J^T + eps I = Λ^-1
    w, v = np.linalg.eigh(lam_inv)
    rel = np.empty(n6)  # the twist error J dq - twist_ref
    for i in range(n6):
        rel[i] = tool_twist[i] - ref_twist[i]
    # sqrt_lam = (v / sqrt(w)) v^T; damping = ζ (sqrt_lam K^½ + K^½ sqrt_lam)
    inv_sqrt_w = 1.0 / np.sqrt(w)
    wrench = np.empty(n6)
    for i in range(n6):
        s = 0.0
        for j in range(n6):
            sl = 0.0
            for k in range(n6):
                sl += v[i, k] * inv_sqrt_w[k] * v[j, k]
            s += damping_ratio * (sl * sqrt_stiffness[j] + sqrt_stiffness[i] * sl) * rel[j]
        wrench[i] = -stiffness[i] * error[i] - s
    if use_acceleration:  # Λ a_ref = v diag(1/w) v^T a_ref
        va = np.zeros(n6)
        for k in range(n6):
            for j in range(n6):
                va[k] += v[j, k] * ref_acceleration[j]
            va[k] /= w[k]
        for i in range(n6):
            s = 0.0
            for k in range(n6):
                s += v[i, k] * va[k]
            wrench[i] += s
    jjt = _product_plus_eps(jac, jt, nullspace_regulariser)  # J J^T + eps I
    y = _spd_solve(jjt, jac)  # (J J^T)^-1 J
    posture = np.empty(n7)
    for i in range(n7):
        posture[i] = (nullspace_stiffness * (home[i] - joints[i])
                      - nullspace_damping * joint_velocities[i])
    # tau = J^T wrench + (I - J^T (J J^T)^-1 J) posture + bias
    ypost = np.zeros(n6)
    for k in range(n6):
        for j in range(n7):
            ypost[k] += y[k, j] * posture[j]
    tau = np.empty(n7)
    for i in range(n7):
        s = 0.0
        for k in range(n6):
            s += jac[k, i] * (wrench[k] - ypost[k])
        tau[i] = s + posture[i] + bias[i]
    return tau


@njit(cache=True)
def limit(tau, last, max_step, limits):
    """tau within max_step of last (the rate limit), then within +-limits (saturation); a NaN
    stays NaN, as with np.clip (it is not hidden as a limit)."""
    out = np.empty_like(tau)
    for i in range(tau.shape[0]):
        t = tau[i]
        if t == t:
            t = min(max(t, last[i] - max_step), last[i] + max_step)
            t = min(max(t, -limits[i]), limits[i])
        out[i] = t
    return out


def warm_up() -> None:
    """Compile the law now (numba caches it beside this file), as `make install` does: the
    first call otherwise pays about 15 s."""
    eye = np.eye(7)
    jac = np.ascontiguousarray(np.eye(6, 7))
    q = np.array([0.0, 0.0, 0.0, 1.0])
    z6, z7 = np.zeros(6), np.zeros(7)
    law(np.zeros(6), np.zeros(3), q, np.zeros(3), q, jac, eye, z6, z6, z6, True, np.ones(6),
        np.ones(6), 1.0, 1.0, 1.0, 1e-6, z7, z7, z7, z7)
    limit(z7, z7, 1.0, np.ones(7))
