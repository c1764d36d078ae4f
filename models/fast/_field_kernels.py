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
owner), so that none of the views and calls below touches a reference count; ``chart_fields``
(with the MLP and the manifold verbs it calls) is inlined into the step loop.  A batch goes
through psi in groups of states whose chart steps run in lock step, so that one pass of the
MLP serves the whole group (``_mlp_kernels.mlp_jvp``).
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
def chart_fields(lay, net, g, t, src, at_centre, gw):
    """inc_q <- F_c(w, t) and dinc_q its derivative, for each state q < g of a group
    (``flow.chart_field``), with (w, dw) the solver block ``src`` (1: w, 3: wt).  The g MLP
    evaluations run as one (``_mlp_kernels.mlp_jvp``); the manifold maps before and after it
    state by state."""
    ftype, fstart, fsize = lay
    za3, cache, blk, _, mw = gw
    m = za3.shape[1]
    n = za3.shape[2]
    for q in range(g):  # z_q = Exp_c(w) with its frame, as the MLP's lanes
        c, dc = blk[q, 0, 0], blk[q, 0, 1:]
        if at_centre:
            za3[q, 0, :] = c
            za3[q, 1:, :] = dc
        else:
            expmap_jvp(ftype, fstart, fsize, c, blk[q, src, 0], dc, blk[q, src, 1:],
                       za3[q, 0], za3[q, 1:], cache[q])
    mlp_jvp(net, t, g, m - 1, mw)
    zo = mw[3]
    b_out = net[5]
    for q in range(g):
        out, dout = blk[q, 2, 0], blk[q, 2, 1:]
        r = q * m
        for o in range(n):
            out[o] = zo[r, o] + b_out[o]
        for k in range(m - 1):
            for o in range(n):
                dout[k, o] = zo[r + 1 + k, o]
        z, dz = za3[q, 0], za3[q, 1:]
        output_tangent_jvp_inplace(ftype, fstart, fsize, z, out, dz, dout)
        if not at_centre:
            chart_velocity_jvp_inplace(ftype, fstart, fsize, blk[q, 0, 0], blk[q, src, 0], out,
                                       blk[q, 0, 1:], blk[q, src, 1:], dout, cache[q])


@njit(cache=True, fastmath={"contract"})
def _axpy(out, y, a, x):
    """out <- y + a x over flat (1 + k) * n blocks (a state and its frame at once)."""
    for q in range(out.shape[0]):
        out[q] = y[q] + a * x[q]


@njit(cache=True, fastmath={"contract"})
def _axpy_div(out, y, a, x, div):
    """out <- y + a (x / div), the division as the training path has it (RK4's sum / 6).  Apart
    from ``_axpy``: x / 1 is x exactly, but a division an element cost 5% of an Euler step on
    R^3 x S^3 (49 elements, not vectorised)."""
    for q in range(out.shape[0]):
        out[q] = y[q] + a * (x[q] / div)


@njit(cache=True)
def _rk4_step(lay, net, g, t, hh, first, gw):
    """w <- w + h (k1 + 2 k2 + 2 k3 + k4) / 6 with its frame, for each state of a group
    (``flow.rk4_increment``)."""
    flat = gw[3]
    for stage in range(4):  # k2, k3 at t + h/2, k4 at t + h
        a = hh if stage == 3 else 0.5 * hh
        for q in range(g):
            if stage == 0:
                flat[q, 3, :] = flat[q, 1]
            else:
                _axpy(flat[q, 3], flat[q, 1], a, flat[q, 2])
        ts = t if stage == 0 else t + a
        chart_fields(lay, net, g, ts, 3, first and stage == 0, gw)
        for q in range(g):
            if stage == 0:
                flat[q, 4, :] = flat[q, 2]
            else:  # acc = k1 + 2 k2 + 2 k3 + k4
                _axpy(flat[q, 4], flat[q, 4], 1.0 if stage == 3 else 2.0, flat[q, 2])
    for q in range(g):
        _axpy_div(flat[q, 1], flat[q, 1], hh, flat[q, 4], 6.0)


@njit(cache=True)
def integrate(lay, net, charts, g, xs, s0, ex, ys, jex, gw):
    """psi(xs[s0 + q]) into ys[s0 + q] and its differential along ex[q] (d, n) into jex[q], for
    the g states q of a group, in lock step (``flow.integrate``, forward).  gw: the group's
    work (``_layout_kernels.carve``): blk[q] holds state q's solver blocks c, w, inc, wt, acc,
    each with its frame, (5, 1 + d, n), flat[q] the same as (5, (1 + d) n)."""
    ftype, fstart, fsize = lay
    n_charts, steps, rk4 = charts
    _, cache, blk, flat, _ = gw
    total = n_charts * steps
    hh = 1.0 / total
    for q in range(g):
        blk[q, 0, 0, :] = xs[s0 + q]
        blk[q, 0, 1:, :] = ex[q]
    for i in range(n_charts):
        for q in range(g):
            flat[q, 1, :] = 0.0
        for j in range(steps):
            t = (i * steps + j) / total
            if rk4:
                _rk4_step(lay, net, g, t, hh, j == 0, gw)
            else:  # Euler: w <- w + h F_c(w, t)
                chart_fields(lay, net, g, t, 1, j == 0, gw)
                for q in range(g):
                    _axpy(flat[q, 1], flat[q, 1], hh, flat[q, 2])
        for q in range(g):  # the next chart's centre: Exp_c(w)
            y = ys[s0 + q]
            expmap_jvp(ftype, fstart, fsize, blk[q, 0, 0], blk[q, 1, 0], blk[q, 0, 1:],
                       blk[q, 1, 1:], y, jex[q], cache[q])
            blk[q, 0, 0, :] = y
            blk[q, 0, 1:, :] = jex[q]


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


@njit(cache=True, nogil=True)
def velocity_batch(xs, out, ys, fp, ip, work):
    """Velocities of a batch xs (N, n) into out (N, n) and psi(xs) into ys (>= N, n).  Returns
    the index of the first state whose pullback matrix was singular (its row of out is NaN),
    or -1.  fp, ip: the model (``_layout_kernels.pack``); work: its work buffer.

    The states go through psi in groups of G (``_layout_kernels.group_size``), the rest state
    by state: the unit direction D psi*(g_n(psi(x))) (``_DiffeoField.latent_direction``), the
    magnitude and the projection."""
    xs, out, ys, fp, ip, work = (borrowed(xs), borrowed(out), borrowed(ys), borrowed(fp),
                                 borrowed(ip), borrowed(work))  # no reference counts inside
    psi, mag, output = unpack(fp, ip)
    (ftype, fstart, fsize), fdim, has_flow, net, charts, y_star = psi
    (ot, os_, oz), project = output
    gw, ex, jex, fy, lg, mat, beta, u, v = carve(work, ip)
    group = ex.shape[0]
    nstate, n = xs.shape
    bad = -1
    for s0 in range(0, nstate, group):
        g = min(group, nstate - s0)
        if has_flow:
            for q in range(g):
                tangent_basis(ftype, fstart, fsize, fdim, xs[s0 + q], ex[q])
            integrate(psi[0], net, charts, g, xs, s0, ex, ys, jex, gw)
        for q in range(g):
            s = s0 + q
            x = xs[s]
            if has_flow:
                unit_log(ftype, fstart, fsize, ys[s], y_star, lg)
                tangent_basis(ftype, fstart, fsize, fdim, ys[s], fy)
                ok = pullback_solve(ex[q], jex[q], fy, lg, mat, beta, u)
            else:  # psi = identity: the canonical field itself
                ys[s, :] = x
                unit_log(ftype, fstart, fsize, x, y_star, u)
                ok = True
            if not ok:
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
