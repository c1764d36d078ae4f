"""Numba kernels of the velocity field: chart steps, psi with its differential, the pullback
solve, the magnitude, one state's velocity and the batch entry points.

Each mirrors a torch function (named in its docstring) on one state.  The model comes as three
tuples (built by ``field.FastField``):

    psi    (lay, fdim, has_flow, net, charts, y_star): the flow manifold's layout
           (ftype, fstart, fsize) and dims, the MLP (``_mlp_kernels``), charts =
           (n_charts, steps_per_chart, rk4), y* = psi(x*)
    mag    (lay, product, centers, sigma, weights, speed, kappa_max, goal_radius, attractor):
           the RBF magnitude on its manifold and the goal factor
    output (lay, project): the data manifold and whether the velocity is projected onto it

Work arrays are views into one buffer preallocated per thread (``_layout_kernels.carve``).
``velocity_batch`` first takes every argument as a borrowed array (``_simd.borrowed``: no
owner), so that none of the views and calls below touches a reference count; ``chart_field``
(with the MLP and the manifold verbs it calls) is inlined into the step loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._layout_kernels import carve, unpack
from ._manifold_kernels import (
    SPD,
    SPDN,
    SPHERE,
    chart_velocity_jvp_inplace,
    dist,
    expmap_jvp,
    output_tangent_jvp_inplace,
    proju_inplace,
    safe_norm,
    tangent_basis,
    unit_log,
)
from ._mlp_kernels import mlp_jvp
from ._simd import borrowed
from ._spd_kernels import normalise as spd_normalise
from ._spdn_kernels import matrix_size
from ._spdn_kernels import normalise as spdn_normalise


# --- the discrete psi with its exact differential (flow.integrate) -------------------------------
@njit(cache=True, inline="always")
def chart_field(lay, net, c, w, t, dc, dw, at_centre, out, dout, ws):
    """F_c(w, t) and its derivative into out, dout (``flow.chart_field``);
    ws = (z, dz, cache, mlp work)."""
    ftype, fstart, fsize = lay
    z, dz, cache, mw = ws
    if at_centre:
        mlp_jvp(net, c, t, dc, out, dout, mw)
        output_tangent_jvp_inplace(ftype, fstart, fsize, c, out, dc, dout)
        return
    expmap_jvp(ftype, fstart, fsize, c, w, dc, dw, z, dz, cache)
    mlp_jvp(net, z, t, dz, out, dout, mw)
    output_tangent_jvp_inplace(ftype, fstart, fsize, z, out, dz, dout)
    chart_velocity_jvp_inplace(ftype, fstart, fsize, c, w, out, dc, dw, dout, cache)


@njit(cache=True, fastmath={"contract"})
def _axpy(out, y, a, x, div):
    """out <- y + a (x / div) over flat (1 + k) * n blocks (a state and its frame at once)."""
    for q in range(out.shape[0]):
        out[q] = y[q] + a * (x[q] / div)


@njit(cache=True)
def _rk4_step(lay, net, c, dc, t, hh, first, sw, ws):
    """w <- w + h (k1 + 2 k2 + 2 k3 + k4) / 6 with its frame (``flow.rk4_increment``)."""
    _, w, _, dw, inc, dinc, wt, dwt, acc, _, flat = sw
    for stage in range(4):  # k2, k3 at t + h/2, k4 at t + h
        a = hh if stage == 3 else 0.5 * hh
        if stage == 0:
            flat[3][:] = flat[1]
        else:
            _axpy(flat[3], flat[1], a, flat[2], 1.0)
        ts = t if stage == 0 else t + a
        chart_field(lay, net, c, wt, ts, dc, dwt, first and stage == 0, inc, dinc, ws)
        if stage == 0:
            flat[4][:] = flat[2]
        else:  # acc = k1 + 2 k2 + 2 k3 + k4
            _axpy(flat[4], flat[4], 1.0 if stage == 3 else 2.0, flat[2], 1.0)
    _axpy(flat[1], flat[1], hh, flat[4], 6.0)


@njit(cache=True)
def integrate(lay, net, charts, x, dx, y, dy, ws, sw):
    """psi(x) into y and its differential along dx (k, n) into dy (``flow.integrate``, forward).
    sw: solver work arrays (c, w, dc, dw, inc, dinc, wt, dwt, acc, dacc, flat): each state
    with its frame one (1 + k, n) block, flat[0..4] those of c, w, inc, wt, acc as vectors."""
    ftype, fstart, fsize = lay
    n_charts, steps, rk4 = charts
    c, w, dc, dw, inc, dinc, _, _, _, _, flat = sw
    total = n_charts * steps
    hh = 1.0 / total
    c[:] = x
    dc[:, :] = dx
    for i in range(n_charts):
        flat[1][:] = 0.0
        for j in range(steps):
            t = (i * steps + j) / total
            if rk4:
                _rk4_step(lay, net, c, dc, t, hh, j == 0, sw, ws)
            else:  # Euler: w <- w + h F_c(w, t)
                chart_field(lay, net, c, w, t, dc, dw, j == 0, inc, dinc, ws)
                _axpy(flat[1], flat[1], hh, flat[2], 1.0)
        expmap_jvp(ftype, fstart, fsize, c, w, dc, dw, y, dy, ws[2])
        c[:] = y
        dc[:, :] = dy


# --- the pullback (pullback.pullback_solve) -----------------------------------------------------
@njit(cache=True)
def solve_small(m, b):
    """b <- m^-1 b by Gaussian elimination with partial pivoting (m is overwritten).
    Returns False when a pivot is exactly zero (torch.linalg.solve raises there)."""
    d = b.shape[0]
    for col in range(d):
        piv = col
        best = abs(m[col, col])
        for r in range(col + 1, d):
            if abs(m[r, col]) > best:
                best = abs(m[r, col])
                piv = r
        if best == 0.0 or not math.isfinite(best):
            return False
        if piv != col:
            for q in range(d):
                tmp = m[col, q]
                m[col, q] = m[piv, q]
                m[piv, q] = tmp
            tmp = b[col]
            b[col] = b[piv]
            b[piv] = tmp
        for r in range(col + 1, d):
            f = m[r, col] / m[col, col]
            for q in range(col + 1, d):
                m[r, q] -= f * m[col, q]
            b[r] -= f * b[col]
    for col in range(d - 1, -1, -1):
        acc = b[col]
        for q in range(col + 1, d):
            acc -= m[col, q] * b[q]
        b[col] = acc / m[col, col]
    return True


@njit(cache=True)
def pullback_solve(ex, jex, fy, gn, mat, beta, u):
    """u <- D psi*(gn): M = fy jex^T, alpha = M^-1 (fy gn), u = ex^T alpha.  False where M is
    singular."""
    d, n = ex.shape
    for b in range(d):
        acc = 0.0
        for i in range(n):
            acc += fy[b, i] * gn[i]
        beta[b] = acc
        for a in range(d):
            acc = 0.0
            for i in range(n):
                acc += fy[b, i] * jex[a, i]
            mat[b, a] = acc
    if not solve_small(mat, beta):
        return False
    for i in range(n):
        acc = 0.0
        for a in range(d):
            acc += ex[a, i] * beta[a]
        u[i] = acc
    return True


# --- the whole velocity (RSDS / EuclideanFlow .velocity) -----------------------------------------
@njit(cache=True)
def magnitude(x, mag):
    """k(x) tanh(d(x, x*) / goal_radius): the RBF magnitude (``field.RBFMagnitude``) times the
    goal factor (``field.goal_factor``)."""
    (mt, ms, mz), product, centers, sigma, rbf_w, speed, kappa_max, goal_radius, attractor = mag
    k = speed
    if centers.shape[0] > 0:
        acc = 0.0
        for j in range(centers.shape[0]):
            dj = dist(mt, ms, mz, product, x, centers[j]) / sigma[j]
            acc += math.exp(-dj * dj) * rbf_w[j]
        k = speed * math.exp(kappa_max * math.tanh(acc / kappa_max))
    return k * math.tanh(dist(mt, ms, mz, product, x, attractor) / goal_radius)


@njit(cache=True)
def direction(x, psi, wk, y, u):
    """u <- the pulled-back unit direction D psi*(g_n(psi(x))), not yet normalised, and y <-
    psi(x) (``_DiffeoField.latent_direction``).  False where the pullback is singular."""
    (ftype, fstart, fsize), fdim, has_flow, net, charts, y_star = psi
    ws, sw, ex, fy, jex, lg, mat, beta = wk
    if not has_flow:  # psi = identity: the canonical field itself
        y[:] = x
        unit_log(ftype, fstart, fsize, x, y_star, u)
        return True
    tangent_basis(ftype, fstart, fsize, fdim, x, ex)
    integrate(psi[0], net, charts, x, ex, y, jex, ws, sw)
    unit_log(ftype, fstart, fsize, y, y_star, lg)
    tangent_basis(ftype, fstart, fsize, fdim, y, fy)
    return pullback_solve(ex, jex, fy, lg, mat, beta, u)


@njit(cache=True, nogil=True)
def velocity_batch(xs, out, ys, fp, ip, work):
    """Velocities of a batch xs (N, n) into out (N, n) and psi(xs) into ys (>= N, n).  Returns
    the index of the first state whose pullback matrix was singular (its row of out is NaN),
    or -1.  fp, ip: the model (``_layout_kernels.pack``); work: its work buffer."""
    xs, out, ys, fp, ip, work = (borrowed(xs), borrowed(out), borrowed(ys), borrowed(fp),
                                 borrowed(ip), borrowed(work))  # no reference counts inside
    psi, mag, output = unpack(fp, ip)
    (ot, os_, oz), project = output
    wk, u, v = carve(work, ip)
    n = xs.shape[1]
    bad = -1
    for s in range(xs.shape[0]):
        x = xs[s]
        if not direction(x, psi, wk, ys[s], u):
            if bad < 0:
                bad = s
            out[s, :] = np.nan
            continue
        un = safe_norm(u)
        if un <= 0:
            un = 1.0
        scale = magnitude(x, mag)
        for i in range(n):
            v[i] = scale * (u[i] / un)
        if project:
            proju_inplace(ot, os_, oz, x, v)
        out[s, :] = v
    return bad


# --- the serving boundary: states from the wire --------------------------------------------------
@njit(cache=True, nogil=True)
def normalise_batch(xs, ftype, fstart, fsize, atol, out):
    """out <- xs (N, n) with every sphere factor scaled to unit norm and every SPD factor
    symmetrised.  Returns the first row that is not finite, has a sphere factor further than
    ``atol`` from unit norm or an SPD factor that ``SPD.check_point`` refuses (not symmetric
    within ``atol``, not positive definite), or -1.  (The skill server's check of a request,
    in one call instead of a dozen numpy ones.)"""
    nstate, n = xs.shape
    for s in range(nstate):
        for i in range(n):
            v = xs[s, i]
            if not math.isfinite(v):
                return s
            out[s, i] = v
        for f in range(ftype.shape[0]):
            a = fstart[f]
            if ftype[f] == SPD and not spd_normalise(xs, s, a, atol, out):
                return s
            if ftype[f] == SPDN and not spdn_normalise(xs, s, a, matrix_size(fsize[f]), atol,
                                                       out):
                return s
            if ftype[f] != SPHERE:
                continue
            acc = 0.0
            for i in range(a, a + fsize[f]):
                acc += out[s, i] * out[s, i]
            nrm = math.sqrt(acc)
            if abs(nrm - 1.0) > atol:
                return s
            for i in range(a, a + fsize[f]):
                out[s, i] = out[s, i] / nrm
    return -1
