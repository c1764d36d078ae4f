"""Numba kernels: the training path's velocity maths, one state at a time, no autograd.

Every function here mirrors one torch function (named in its docstring) on one state: the
same charts, steps, series/closed-form branches and thresholds, so the result agrees with the
torch path to float64 rounding (amplified only by the conditioning of the pullback solve).
Two deliberate differences, both at the rounding level: the MLP's dot products may be
reassociated (vectorised), and its tanh is computed from one exp (``tanh`` below).

A manifold is a *layout*: per factor its type (``EUCLID`` or ``SPHERE``), first ambient
coordinate, number of coordinates and intrinsic dimension.  A frame is a (k, n) array of k
directional derivatives; products carry the full frame through every factor, as
``Product._map_jvp`` does.  Work arrays are allocated once per batch call, not per state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

EUCLID = 0
SPHERE = 1

TINY = np.finfo(np.float64).tiny
SQRT_TINY = math.sqrt(TINY)
SERIES_BELOW = 1e-2  # _series._SERIES_BELOW[float64]
LOG_SERIES_BELOW = 1e-4  # sphere._LOG_SERIES_BELOW[float64]


# --- scalar series (models/manifolds/_series.py) -------------------------------------------------
@njit(cache=True)
def cos_sinc_q2(s):
    """cos(r), sin(r)/r, (r cos r - sin r)/r^3 at s = r^2 (``_series.cos_sinc_q2``)."""
    if s < SERIES_BELOW:
        cos = ((((-1.0 / 3628800 * s + 1.0 / 40320) * s - 1.0 / 720) * s + 1.0 / 24) * s
               - 0.5) * s + 1.0
        sinc = ((((-1.0 / 39916800 * s + 1.0 / 362880) * s - 1.0 / 5040) * s + 1.0 / 120) * s
                - 1.0 / 6) * s + 1.0
        q2 = ((((1.0 / 518918400 * s - 1.0 / 3991680) * s + 1.0 / 45360) * s - 1.0 / 840) * s
              + 1.0 / 30) * s - 1.0 / 3
        return cos, sinc, q2
    r = math.sqrt(s)
    cos = math.cos(r)
    sinc = math.sin(r) / r
    return cos, sinc, (cos - sinc) / s


@njit(cache=True)
def dq2_ds(s, sinc, q2):
    """d q2 / d(r^2) (``_series.dq2_ds``)."""
    if s < SERIES_BELOW:
        return (((5.0 / 518918400 * s - 4.0 / 3991680) * s + 3.0 / 45360) * s
                - 2.0 / 840) * s + 1.0 / 30
    return -(sinc + 3.0 * q2) / (2.0 * s)


# --- manifold verbs on one state --------------------------------------------------------------
@njit(cache=True)
def tangent_basis(ftype, fstart, fsize, fdim, x, out):
    """Orthonormal rows spanning T_x into out (d, n) (``tangent_basis`` of each manifold)."""
    out[:, :] = 0.0
    row = 0
    for f in range(ftype.shape[0]):
        a = fstart[f]
        m = fsize[f]
        if ftype[f] == EUCLID:
            for i in range(m):
                out[row + i, a + i] = 1.0
        else:  # Householder H with H e_n = -sign(x_n) x; its first n-1 rows span T_x
            sign = 1.0 if x[a + m - 1] >= 0 else -1.0
            vv = 0.0
            for i in range(m):
                vi = x[a + i] + (sign if i == m - 1 else 0.0)
                vv += vi * vi
            for r in range(m - 1):
                vr = x[a + r]
                for i in range(m):
                    vi = x[a + i] + (sign if i == m - 1 else 0.0)
                    out[row + r, a + i] = (1.0 if i == r else 0.0) - 2.0 * vr * vi / vv
        row += fdim[f]


@njit(cache=True)
def logmap(ftype, fstart, fsize, x, y, out):
    """Log_x(y) (``Sphere.logmap`` / ``Euclidean.logmap`` per factor)."""
    for f in range(ftype.shape[0]):
        a = fstart[f]
        m = fsize[f]
        if ftype[f] == EUCLID:
            for i in range(a, a + m):
                out[i] = y[i] - x[i]
            continue
        c = 0.0
        for i in range(a, a + m):
            c += x[i] * y[i]
        s2 = 0.0
        for i in range(a, a + m):
            ui = y[i] - c * x[i]
            out[i] = ui
            s2 += ui * ui
        if c < 0 and s2 < SQRT_TINY:  # cut locus: pi times the first tangent basis row
            sign = 1.0 if x[a + m - 1] >= 0 else -1.0
            vv = 0.0
            for i in range(m):
                vi = x[a + i] + (sign if i == m - 1 else 0.0)
                vv += vi * vi
            v0 = x[a]
            for i in range(m):
                vi = x[a + i] + (sign if i == m - 1 else 0.0)
                out[a + i] = math.pi * ((1.0 if i == 0 else 0.0) - 2.0 * v0 * vi / vv)
            continue
        if s2 < LOG_SERIES_BELOW and c > 0:
            ratio = 1 + s2 * (1 / 6 + s2 * (3 / 40 + s2 * (5 / 112 + s2 * 35 / 1152)))
        else:
            s = math.sqrt(max(s2, TINY))
            ratio = math.atan2(s, c) / s
        for i in range(a, a + m):
            out[i] = ratio * out[i]


@njit(cache=True)
def safe_norm(v):
    n2 = 0.0
    for i in range(v.shape[0]):
        n2 += v[i] * v[i]
    return math.sqrt(n2) if n2 > TINY else 0.0


@njit(cache=True)
def dist(ftype, fstart, fsize, product, x, y):
    """Geodesic distance (``Euclidean/Sphere/Product.dist``)."""
    acc = 0.0
    single = 0.0
    for f in range(ftype.shape[0]):
        a = fstart[f]
        m = fsize[f]
        if ftype[f] == EUCLID:
            n2 = 0.0
            for i in range(a, a + m):
                di = y[i] - x[i]
                n2 += di * di
            d = math.sqrt(n2) if n2 > TINY else 0.0
        else:
            c = 0.0
            for i in range(a, a + m):
                c += x[i] * y[i]
            s2 = 0.0
            for i in range(a, a + m):
                ui = y[i] - c * x[i]
                s2 += ui * ui
            d = math.atan2(math.sqrt(max(s2, TINY)), c)
        acc += d * d
        single = d
    if not product:
        return single
    return math.sqrt(acc) if acc > TINY else 0.0


@njit(cache=True)
def proju_inplace(ftype, fstart, fsize, x, v):
    """v <- proju_x(v) (``Sphere.proju``; identity on Euclidean factors)."""
    for f in range(ftype.shape[0]):
        if ftype[f] == EUCLID:
            continue
        a = fstart[f]
        m = fsize[f]
        xv = 0.0
        for i in range(a, a + m):
            xv += x[i] * v[i]
        for i in range(a, a + m):
            v[i] = v[i] - xv * x[i]


# --- differentials (manifolds: expmap_jvp / chart_map_jvp, proju_jvp, chart_velocity_jvp) ------
@njit(cache=True)
def expmap_jvp(ftype, fstart, fsize, c, w, dc, dw, z, dz, cache):
    """z = Exp_c(w) and dz along the frames dc, dw; cache[f] = (s, cos, sinc, q2)."""
    kd = dc.shape[0]
    for f in range(ftype.shape[0]):
        a = fstart[f]
        b = a + fsize[f]
        if ftype[f] == EUCLID:
            for i in range(a, b):
                z[i] = c[i] + w[i]
            for k in range(kd):
                for i in range(a, b):
                    dz[k, i] = dc[k, i] + dw[k, i]
            continue
        s = 0.0
        for i in range(a, b):
            s += w[i] * w[i]
        cos, sinc, q2 = cos_sinc_q2(s)
        cache[f, 0] = s
        cache[f, 1] = cos
        cache[f, 2] = sinc
        cache[f, 3] = q2
        for i in range(a, b):
            z[i] = cos * c[i] + sinc * w[i]
        for k in range(kd):
            ds = 0.0
            for i in range(a, b):
                ds += dw[k, i] * w[i]
            ds = 2.0 * ds
            for i in range(a, b):
                radial = -0.5 * sinc * c[i] + 0.5 * q2 * w[i]
                dz[k, i] = cos * dc[k, i] + (sinc * dw[k, i] + ds * radial)


@njit(cache=True)
def proju_jvp_inplace(ftype, fstart, fsize, x, v, dx, dv):
    """(v, dv) <- (proju_x(v), its derivative along the frames dx, dv) (``Sphere.proju_jvp``)."""
    kd = dx.shape[0]
    for f in range(ftype.shape[0]):
        if ftype[f] == EUCLID:
            continue
        a = fstart[f]
        b = a + fsize[f]
        xv = 0.0
        for i in range(a, b):
            xv += x[i] * v[i]
        for k in range(kd):
            dxv = 0.0
            for i in range(a, b):
                dxv += dx[k, i] * v[i]
            dvx = 0.0
            for i in range(a, b):
                dvx += dv[k, i] * x[i]
            dxv = dxv + dvx
            for i in range(a, b):
                dv[k, i] = (-dxv * x[i] + dv[k, i]) - xv * dx[k, i]
        for i in range(a, b):
            v[i] = v[i] - xv * x[i]


@njit(cache=True)
def chart_velocity_jvp_inplace(ftype, fstart, fsize, c, w, xi, dc, dw, dxi, cache):
    """(xi, dxi) <- F = D Log_c(Exp_c(w))[xi] and its derivative (``Sphere.chart_velocity_jvp``;
    the identity on Euclidean factors).  ``cache`` from ``expmap_jvp`` at (c, w)."""
    kd = dc.shape[0]
    for f in range(ftype.shape[0]):
        if ftype[f] == EUCLID:
            continue
        a = fstart[f]
        b = a + fsize[f]
        s = cache[f, 0]
        cos = cache[f, 1]
        sinc = cache[f, 2]
        q2 = cache[f, 3]
        p = 1.0 / sinc
        m = s * sinc
        q = -q2 / sinc
        xw = 0.0
        xc = 0.0
        for i in range(a, b):
            xw += xi[i] * w[i]
            xc += xi[i] * c[i]
        aa = cos * xw - m * xc
        dq2 = dq2_ds(s, sinc, q2)
        dcos = -0.5 * sinc
        dsinc = 0.5 * q2
        dp = -dsinc / sinc ** 2
        dm = sinc + s * dsinc
        dq = -dq2 / sinc + q2 * dsinc / sinc ** 2
        for k in range(kd):
            ds = 0.0
            dxw1 = 0.0
            dxw2 = 0.0
            dxc1 = 0.0
            dxc2 = 0.0
            for i in range(a, b):
                ds += dw[k, i] * w[i]
                dxw1 += dxi[k, i] * w[i]
                dxw2 += dw[k, i] * xi[i]
                dxc1 += dxi[k, i] * c[i]
                dxc2 += dc[k, i] * xi[i]
            ds = 2.0 * ds
            da = ds * (dcos * xw - dm * xc) + cos * (dxw1 + dxw2) - m * (dxc1 + dxc2)
            for i in range(a, b):
                qwc = q * w[i] + c[i]
                d = da * qwc + ds * (dp * xi[i] + aa * dq * w[i])
                dxi[k, i] = d + p * dxi[k, i] + (aa * q) * dw[k, i] + aa * dc[k, i]
        for i in range(a, b):
            xi[i] = p * xi[i] + aa * (q * w[i] + c[i])


@njit(cache=True)
def tanh(x):
    """tanh by one exp (libm's tanh costs ~2.5 exps): 1 - 2 / (exp(2x) + 1), odd-symmetric.
    Its absolute error is < 3e-16 everywhere (relative error grows only for |x| << 1, where
    the activations enter the next layer additively, so the velocity is unaffected)."""
    ax = abs(x)
    if ax > 19.0:  # tanh = 1 to float64 precision
        t = 1.0
    else:
        t = 1.0 - 2.0 / (math.exp(2.0 * ax) + 1.0)
    return t if x >= 0 else -t


# --- eta: the tanh MLP with its analytic Jacobian (flow.mlp_jvp) ---------------------------------
@njit(cache=True, fastmath={"reassoc", "contract", "nsz", "arcp"})
def mlp_jvp(w_in, b_in, w_hid, b_hid, w_out, b_out, z, t, dz, e, de, h, h2, dh, dh2, g):
    """e = eta(z, t), de = D_z eta along dz (k, n) (``flow.mlp_jvp``), weights (fan_out,
    fan_in) as in torch.  The dot products may be reassociated (vectorised): the result
    differs from torch's only by the rounding of the sums."""
    n = z.shape[0]
    width = b_in.shape[0]
    kd = dz.shape[0]
    for o in range(width):
        acc = 0.0
        for i in range(n):
            acc += z[i] * w_in[o, i]
        h[o] = acc + t * w_in[o, n] + b_in[o]
        for k in range(kd):
            acc = 0.0
            for i in range(n):
                acc += dz[k, i] * w_in[o, i]
            dh[k, o] = acc
    for layer in range(w_hid.shape[0]):
        for o in range(width):
            a = tanh(h[o])
            h2[o] = a
            g[o] = 1.0 - a * a
        for k in range(kd):
            for i in range(width):
                dh2[k, i] = g[i] * dh[k, i]
        for o in range(width):
            acc = 0.0
            for i in range(width):
                acc += h2[i] * w_hid[layer, o, i]
            h[o] = acc + b_hid[layer, o]
            for k in range(kd):
                acc = 0.0
                for i in range(width):
                    acc += dh2[k, i] * w_hid[layer, o, i]
                dh[k, o] = acc
    for o in range(width):
        a = tanh(h[o])
        h2[o] = a
        g[o] = 1.0 - a * a
    for k in range(kd):
        for i in range(width):
            dh2[k, i] = g[i] * dh[k, i]
    for o in range(b_out.shape[0]):
        acc = 0.0
        for i in range(width):
            acc += h2[i] * w_out[o, i]
        e[o] = acc + b_out[o]
        for k in range(kd):
            acc = 0.0
            for i in range(width):
                acc += dh2[k, i] * w_out[o, i]
            de[k, o] = acc


# --- the discrete psi with its exact differential (flow.integrate) -------------------------------
@njit(cache=True)
def chart_field(lay, net, c, w, t, dc, dw, at_centre, out, dout, ws):
    """F_c(w, t) and its derivative into out, dout (``flow.chart_field``)."""
    ftype, fstart, fsize = lay
    w_in, b_in, w_hid, b_hid, w_out, b_out = net
    z, dz, cache, h, h2, dh, dh2, g = ws
    if at_centre:
        mlp_jvp(w_in, b_in, w_hid, b_hid, w_out, b_out, c, t, dc, out, dout, h, h2, dh, dh2, g)
        proju_jvp_inplace(ftype, fstart, fsize, c, out, dc, dout)
        return
    expmap_jvp(ftype, fstart, fsize, c, w, dc, dw, z, dz, cache)
    mlp_jvp(w_in, b_in, w_hid, b_hid, w_out, b_out, z, t, dz, out, dout, h, h2, dh, dh2, g)
    proju_jvp_inplace(ftype, fstart, fsize, z, out, dz, dout)
    chart_velocity_jvp_inplace(ftype, fstart, fsize, c, w, out, dc, dw, dout, cache)


@njit(cache=True)
def integrate(lay, net, x, dx, n_charts, steps, rk4, y, dy, ws, sw):
    """psi(x) into y and its differential along dx (k, n) into dy (``flow.integrate``, forward).
    sw: solver work arrays (c, w, dc, dw, inc, dinc, wt, dwt, acc, dacc)."""
    ftype, fstart, fsize = lay
    c, w, dc, dw, inc, dinc, wt, dwt, acc, dacc = sw
    cache = ws[2]
    total = n_charts * steps
    hh = 1.0 / total
    c[:] = x
    dc[:, :] = dx
    kd, n = dw.shape
    n_stages = 4 if rk4 else 1
    for i in range(n_charts):
        w[:] = 0.0
        dw[:, :] = 0.0
        for j in range(steps):
            t = (i * steps + j) / total
            # one chart_field call site for both solvers (it is large once inlined)
            for stage in range(n_stages):
                if stage == 0:
                    wt[:] = w
                    dwt[:, :] = dw
                    ts = t
                else:  # RK4 (flow.rk4_increment): k2, k3 at t + h/2, k4 at t + h
                    a = hh if stage == 3 else 0.5 * hh
                    ts = t + hh if stage == 3 else t + 0.5 * hh
                    for q in range(n):
                        wt[q] = w[q] + a * inc[q]
                    for r in range(kd):
                        for q in range(n):
                            dwt[r, q] = dw[r, q] + a * dinc[r, q]
                chart_field(lay, net, c, wt, ts, dc, dwt, j == 0 and stage == 0, inc, dinc, ws)
                if stage == 0:
                    acc[:] = inc
                    dacc[:, :] = dinc
                else:  # acc = k1 + 2 k2 + 2 k3 + k4
                    wgt = 1.0 if stage == 3 else 2.0
                    for q in range(n):
                        acc[q] = acc[q] + wgt * inc[q]
                    for r in range(kd):
                        for q in range(n):
                            dacc[r, q] = dacc[r, q] + wgt * dinc[r, q]
            if rk4:
                for q in range(n):
                    w[q] = w[q] + hh * (acc[q] / 6)
                for r in range(kd):
                    for q in range(n):
                        dw[r, q] = dw[r, q] + hh * (dacc[r, q] / 6)
            else:  # Euler
                for q in range(n):
                    w[q] = w[q] + hh * acc[q]
                for r in range(kd):
                    for q in range(n):
                        dw[r, q] = dw[r, q] + hh * dacc[r, q]
        expmap_jvp(ftype, fstart, fsize, c, w, dc, dw, y, dy, cache)
        c[:] = y
        dc[:, :] = dy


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


# --- the whole velocity (RSDS / EuclideanFlow .velocity) -----------------------------------------
@njit(cache=True, nogil=True)
def velocity_batch(xs, out, ys, flay, fdim, has_flow, net, n_charts, steps, rk4, y_star,
                   mlay, mag_product, centers, sigma, rbf_w, speed, kappa_max, goal_radius,
                   attractor, olay, project):
    """Velocities of a batch xs (N, n) into out (N, n) and psi(xs) into ys (N, n).  Returns
    the index of the first state whose pullback matrix was singular, or -1.

    flay/fdim: flow-manifold layout (the data manifold for RSDS, R^n for EuclideanFlow);
    mlay/mag_product: the magnitude's manifold; olay/project: the output projection."""
    ftype, fstart, fsize = flay
    nstate, n = xs.shape
    d = 0
    for f in range(fdim.shape[0]):
        d += fdim[f]
    width = net[1].shape[0]
    nf = ftype.shape[0]
    ws = (np.empty(n), np.empty((d, n)), np.empty((nf, 4)), np.empty(width), np.empty(width),
          np.empty((d, width)), np.empty((d, width)), np.empty(width))
    sw = (np.empty(n), np.empty(n), np.empty((d, n)), np.empty((d, n)), np.empty(n),
          np.empty((d, n)), np.empty(n), np.empty((d, n)), np.empty(n), np.empty((d, n)))
    ex = np.empty((d, n))
    fy = np.empty((d, n))
    jex = np.empty((d, n))
    y = np.empty(n)
    lg = np.empty(n)
    u = np.empty(n)
    mat = np.empty((d, d))
    beta = np.empty(d)
    v = np.empty(n)
    bad = -1
    for s in range(nstate):
        x = xs[s]
        if has_flow:
            tangent_basis(ftype, fstart, fsize, fdim, x, ex)
            integrate(flay, net, x, ex, n_charts, steps, rk4, y, jex, ws, sw)
            ys[s] = y
            logmap(ftype, fstart, fsize, y, y_star, lg)
            r = safe_norm(lg)
            nrm = r if r > 0 else 1.0
            for i in range(n):
                lg[i] = lg[i] / nrm
            # pullback_solve: M = fy jex^T, alpha = M^-1 (fy gn), u = ex^T alpha
            tangent_basis(ftype, fstart, fsize, fdim, y, fy)
            for b in range(d):
                acc = 0.0
                for i in range(n):
                    acc += fy[b, i] * lg[i]
                beta[b] = acc
                for a in range(d):
                    acc = 0.0
                    for i in range(n):
                        acc += fy[b, i] * jex[a, i]
                    mat[b, a] = acc
            if not solve_small(mat, beta):
                if bad < 0:
                    bad = s
                for i in range(n):
                    out[s, i] = np.nan
                continue
            for i in range(n):
                acc = 0.0
                for a in range(d):
                    acc += ex[a, i] * beta[a]
                u[i] = acc
        else:
            ys[s] = x
            logmap(ftype, fstart, fsize, x, y_star, lg)
            r = safe_norm(lg)
            nrm = r if r > 0 else 1.0
            for i in range(n):
                u[i] = lg[i] / nrm
        un = safe_norm(u)
        if un <= 0:
            un = 1.0
        # magnitude k(x) (field.RBFMagnitude) times the goal factor tanh(d(x, x*) / goal_radius)
        k = speed
        mt, ms, mz = mlay
        if centers.shape[0] > 0:
            acc = 0.0
            for j in range(centers.shape[0]):
                dj = dist(mt, ms, mz, mag_product, x, centers[j]) / sigma[j]
                acc += math.exp(-dj * dj) * rbf_w[j]
            k = speed * math.exp(kappa_max * math.tanh(acc / kappa_max))
        scale = k * math.tanh(dist(mt, ms, mz, mag_product, x, attractor) / goal_radius)
        for i in range(n):
            v[i] = scale * (u[i] / un)
        if project:
            ot, os_, oz = olay
            proju_inplace(ot, os_, oz, x, v)
        for i in range(n):
            out[s, i] = v[i]
    return bad


# --- the serving boundary: states from the wire --------------------------------------------------
@njit(cache=True, nogil=True)
def normalise_batch(xs, ftype, fstart, fsize, atol, out):
    """out <- xs (N, n) with every sphere factor scaled to unit norm.  Returns the first row
    that is not finite or has a sphere factor further than ``atol`` from unit norm, or -1.
    (The skill server's check of a request, in one call instead of a dozen numpy ones.)"""
    nstate, n = xs.shape
    for s in range(nstate):
        for i in range(n):
            v = xs[s, i]
            if not math.isfinite(v):
                return s
            out[s, i] = v
        for f in range(ftype.shape[0]):
            if ftype[f] != SPHERE:
                continue
            a = fstart[f]
            acc = 0.0
            for i in range(a, a + fsize[f]):
                acc += out[s, i] * out[s, i]
            nrm = math.sqrt(acc)
            if abs(nrm - 1.0) > atol:
                return s
            for i in range(a, a + fsize[f]):
                out[s, i] = out[s, i] / nrm
    return -1
