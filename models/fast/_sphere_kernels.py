"""Numba kernels of the sphere's scalar series, its tangent basis and the chart step's
differentials, one factor of one state (``models/manifolds/_series.py`` and
``sphere.py``; ``_manifold_kernels`` dispatches to them per factor)."""

from __future__ import annotations

import math

import torch
from numba import njit

from ..manifolds import _series

# the torch path's float64 threshold, read from it so that the two cannot drift apart
SERIES_BELOW = _series._SERIES_BELOW[torch.float64]


# --- scalar series (models/manifolds/_series.py) -------------------------------------------------
@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def dq2_ds(s, sinc, q2):
    """d q2 / d(r^2) (``_series.dq2_ds``)."""
    if s < SERIES_BELOW:
        return (((5.0 / 518918400 * s - 4.0 / 3991680) * s + 3.0 / 45360) * s
                - 2.0 / 840) * s + 1.0 / 30
    return -(sinc + 3.0 * q2) / (2.0 * s)


@njit(cache=True)
def householder(x, a, m):
    """(sign, |v|^2) of v = x_f + sign(x_last) e_last for the sphere factor x_f = x[a:a+m]: the
    reflection H = I - 2 v v^T / |v|^2 maps e_last to -sign x_f, so its first m-1 rows span
    the tangent space (``Sphere.tangent_basis``)."""
    sign = 1.0 if x[a + m - 1] >= 0 else -1.0
    vv = 0.0
    for i in range(m):
        vi = x[a + i] + (sign if i == m - 1 else 0.0)
        vv += vi * vi
    return sign, vv


@njit(cache=True)
def householder_row(x, a, m, r, sign, vv, scale, out):
    """out[a:a+m] <- scale * row r (< m - 1) of the reflection of ``householder``."""
    vr = x[a + r]
    for i in range(m):
        vi = x[a + i] + (sign if i == m - 1 else 0.0)
        out[a + i] = scale * ((1.0 if i == r else 0.0) - 2.0 * vr * vi / vv)


@njit(cache=True)
def sphere_cos_sin2(x, y, a, m):
    """(cos, sin^2) of the angle between the unit vectors x[a:a+m] and y[a:a+m]; the sine from
    the residual y - cos x, which stays accurate where the angle is small."""
    c = 0.0
    for i in range(a, a + m):
        c += x[i] * y[i]
    s2 = 0.0
    for i in range(a, a + m):
        ui = y[i] - c * x[i]
        s2 += ui * ui
    return c, s2


# --- the chart step's differentials on an S^3 factor x[a:a+4] (orientations) ---------------------
# The factor's four coordinates are held in scalars, so that they stay in registers across the
# loop over the frame's directions: written as loops over i, every store into the frame made
# LLVM reload them (the arrays may alias), and a loop's set-up for a runtime count of 4 cost
# more than its arithmetic (an S^3 Exp differential over 6 directions: 80 ns as loops, 26 ns
# as scalars; a pose query 1.15-1.20x faster).  The terms are added in the loops' order, so the
# values are the same.  S^2 done the same way measured 1.02-1.03x, within the noise, for 40%
# more compile time: it keeps the loops.
@njit(cache=True, inline="always")
def _chart_velocity_terms(cache, f):
    """The scalars of the chart velocity at s = |w|^2, from ``expmap_jvp``'s cache[f], and their
    derivatives in s: (cos, p = 1/sinc, m = s sinc, q = -q2/sinc, dcos, dp, dm, dq)."""
    s = cache[f, 0]
    cos = cache[f, 1]
    sinc = cache[f, 2]
    q2 = cache[f, 3]
    dsinc = 0.5 * q2
    dq = -dq2_ds(s, sinc, q2) / sinc + q2 * dsinc / sinc ** 2
    return (cos, 1.0 / sinc, s * sinc, -q2 / sinc, -0.5 * sinc, -dsinc / sinc ** 2,
            sinc + s * dsinc, dq)


@njit(cache=True, inline="always")
def _get(x, a):
    return x[a], x[a + 1], x[a + 2], x[a + 3]


@njit(cache=True, inline="always")
def _row(x, k, a):
    return x[k, a], x[k, a + 1], x[k, a + 2], x[k, a + 3]


@njit(cache=True, inline="always")
def _dot(p, q):
    return ((p[0] * q[0] + p[1] * q[1]) + p[2] * q[2]) + p[3] * q[3]


@njit(cache=True, inline="always")
def _put(x, a, v0, v1, v2, v3):
    x[a] = v0
    x[a + 1] = v1
    x[a + 2] = v2
    x[a + 3] = v3


@njit(cache=True, inline="always")
def _put_row(x, k, a, v0, v1, v2, v3):
    x[k, a] = v0
    x[k, a + 1] = v1
    x[k, a + 2] = v2
    x[k, a + 3] = v3


@njit(cache=True, inline="always")
def _expmap_jvp_s3(a, c, w, dc, dw, z, dz, cache, f):
    """z = Exp_c(w) and dz along the frames dc, dw; cache[f] = (s, cos, sinc, q2)."""
    cv = _get(c, a)
    wv = _get(w, a)
    s = _dot(wv, wv)
    cos, sinc, q2 = cos_sinc_q2(s)
    cache[f, 0] = s
    cache[f, 1] = cos
    cache[f, 2] = sinc
    cache[f, 3] = q2
    _put(z, a, cos * cv[0] + sinc * wv[0], cos * cv[1] + sinc * wv[1],
         cos * cv[2] + sinc * wv[2], cos * cv[3] + sinc * wv[3])
    r0 = -0.5 * sinc * cv[0] + 0.5 * q2 * wv[0]
    r1 = -0.5 * sinc * cv[1] + 0.5 * q2 * wv[1]
    r2 = -0.5 * sinc * cv[2] + 0.5 * q2 * wv[2]
    r3 = -0.5 * sinc * cv[3] + 0.5 * q2 * wv[3]
    for k in range(dc.shape[0]):
        e = _row(dw, k, a)
        d = _row(dc, k, a)
        ds = 2.0 * _dot(e, wv)
        _put_row(dz, k, a, cos * d[0] + (sinc * e[0] + ds * r0),
                 cos * d[1] + (sinc * e[1] + ds * r1), cos * d[2] + (sinc * e[2] + ds * r2),
                 cos * d[3] + (sinc * e[3] + ds * r3))


@njit(cache=True, inline="always")
def _output_tangent_jvp_s3(a, x, v, dx, dv):
    """(v, dv) <- (proju_x(v), its derivative along the frames dx, dv)."""
    xs = _get(x, a)
    vs = _get(v, a)
    xv = _dot(xs, vs)
    for k in range(dx.shape[0]):
        e = _row(dx, k, a)
        g = _row(dv, k, a)
        dxv = _dot(e, vs) + _dot(g, xs)
        _put_row(dv, k, a, (-dxv * xs[0] + g[0]) - xv * e[0],
                 (-dxv * xs[1] + g[1]) - xv * e[1], (-dxv * xs[2] + g[2]) - xv * e[2],
                 (-dxv * xs[3] + g[3]) - xv * e[3])
    _put(v, a, vs[0] - xv * xs[0], vs[1] - xv * xs[1], vs[2] - xv * xs[2],
         vs[3] - xv * xs[3])


@njit(cache=True, inline="always")
def _chart_velocity_jvp_s3(a, c, w, xi, dc, dw, dxi, cache, f):
    """(xi, dxi) <- F = D Log_c(Exp_c(w))[xi] and its derivative (``Sphere.chart_velocity_jvp``);
    ``cache[f]`` from ``expmap_jvp`` at (c, w)."""
    cos, p, mm, q, dcos, dp, dm, dq = _chart_velocity_terms(cache, f)
    cv = _get(c, a)
    wv = _get(w, a)
    xv = _get(xi, a)
    xw = _dot(xv, wv)
    xc = _dot(xv, cv)
    aa = cos * xw - mm * xc
    qwc0 = q * wv[0] + cv[0]
    qwc1 = q * wv[1] + cv[1]
    qwc2 = q * wv[2] + cv[2]
    qwc3 = q * wv[3] + cv[3]
    aq = aa * q
    for k in range(dc.shape[0]):
        e = _row(dw, k, a)
        g = _row(dxi, k, a)
        d = _row(dc, k, a)
        ds = 2.0 * _dot(e, wv)
        da = (ds * (dcos * xw - dm * xc) + cos * (_dot(g, wv) + _dot(e, xv))
              - mm * (_dot(g, cv) + _dot(d, xv)))
        t0 = da * qwc0 + ds * (dp * xv[0] + aa * dq * wv[0])
        t1 = da * qwc1 + ds * (dp * xv[1] + aa * dq * wv[1])
        t2 = da * qwc2 + ds * (dp * xv[2] + aa * dq * wv[2])
        t3 = da * qwc3 + ds * (dp * xv[3] + aa * dq * wv[3])
        _put_row(dxi, k, a, t0 + p * g[0] + aq * e[0] + aa * d[0],
                 t1 + p * g[1] + aq * e[1] + aa * d[1], t2 + p * g[2] + aq * e[2] + aa * d[2],
                 t3 + p * g[3] + aq * e[3] + aa * d[3])
    _put(xi, a, p * xv[0] + aa * qwc0, p * xv[1] + aa * qwc1, p * xv[2] + aa * qwc2,
         p * xv[3] + aa * qwc3)


@njit(cache=True, inline="always")
def expmap_jvp(a, m, c, w, dc, dw, z, dz, cache, f):
    """z = Exp_c(w) and dz along the frames dc, dw on the sphere factor x[a:a+m]; cache[f] =
    (s, cos, sinc, q2)."""
    if m == 4:
        _expmap_jvp_s3(a, c, w, dc, dw, z, dz, cache, f)
    else:
        _expmap_jvp_loops(a, m, c, w, dc, dw, z, dz, cache, f)


@njit(cache=True, inline="always")
def output_tangent_jvp(a, m, x, v, dx, dv):
    """(v, dv) <- (proju_x(v), its derivative along the frames dx, dv) on x[a:a+m]."""
    if m == 4:
        _output_tangent_jvp_s3(a, x, v, dx, dv)
    else:
        _output_tangent_jvp_loops(a, m, x, v, dx, dv)


@njit(cache=True, inline="always")
def chart_velocity_jvp(a, m, c, w, xi, dc, dw, dxi, cache, f):
    """(xi, dxi) <- F = D Log_c(Exp_c(w))[xi] and its derivative on x[a:a+m]."""
    if m == 4:
        _chart_velocity_jvp_s3(a, c, w, xi, dc, dw, dxi, cache, f)
    else:
        _chart_velocity_jvp_loops(a, m, c, w, xi, dc, dw, dxi, cache, f)


# --- the same on a sphere of any size, as loops over the coordinates ----------------------------
@njit(cache=True, inline="always")
def _expmap_jvp_loops(a, m, c, w, dc, dw, z, dz, cache, f):
    s = 0.0
    for i in range(a, a + m):
        s += w[i] * w[i]
    cos, sinc, q2 = cos_sinc_q2(s)
    cache[f, 0] = s
    cache[f, 1] = cos
    cache[f, 2] = sinc
    cache[f, 3] = q2
    for i in range(a, a + m):
        z[i] = cos * c[i] + sinc * w[i]
    for k in range(dc.shape[0]):
        ds = 0.0
        for i in range(a, a + m):
            ds += dw[k, i] * w[i]
        ds = 2.0 * ds
        for i in range(a, a + m):
            radial = -0.5 * sinc * c[i] + 0.5 * q2 * w[i]
            dz[k, i] = cos * dc[k, i] + (sinc * dw[k, i] + ds * radial)


@njit(cache=True, inline="always")
def _output_tangent_jvp_loops(a, m, x, v, dx, dv):
    xv = 0.0
    for i in range(a, a + m):
        xv += x[i] * v[i]
    for k in range(dx.shape[0]):
        dxv = 0.0
        for i in range(a, a + m):
            dxv += dx[k, i] * v[i]
        dvx = 0.0
        for i in range(a, a + m):
            dvx += dv[k, i] * x[i]
        dxv = dxv + dvx
        for i in range(a, a + m):
            dv[k, i] = (-dxv * x[i] + dv[k, i]) - xv * dx[k, i]
    for i in range(a, a + m):
        v[i] = v[i] - xv * x[i]


@njit(cache=True, inline="always")
def _chart_velocity_jvp_loops(a, m, c, w, xi, dc, dw, dxi, cache, f):
    cos, p, mm, q, dcos, dp, dm, dq = _chart_velocity_terms(cache, f)
    xw = 0.0
    xc = 0.0
    for i in range(a, a + m):
        xw += xi[i] * w[i]
        xc += xi[i] * c[i]
    aa = cos * xw - mm * xc
    for k in range(dc.shape[0]):
        ds = 0.0
        dxw1 = 0.0
        dxw2 = 0.0
        dxc1 = 0.0
        dxc2 = 0.0
        for i in range(a, a + m):
            ds += dw[k, i] * w[i]
            dxw1 += dxi[k, i] * w[i]
            dxw2 += dw[k, i] * xi[i]
            dxc1 += dxi[k, i] * c[i]
            dxc2 += dc[k, i] * xi[i]
        ds = 2.0 * ds
        da = ds * (dcos * xw - dm * xc) + cos * (dxw1 + dxw2) - mm * (dxc1 + dxc2)
        for i in range(a, a + m):
            qwc = q * w[i] + c[i]
            d = da * qwc + ds * (dp * xi[i] + aa * dq * w[i])
            dxi[k, i] = d + p * dxi[k, i] + (aa * q) * dw[k, i] + aa * dc[k, i]
    for i in range(a, a + m):
        xi[i] = p * xi[i] + aa * (q * w[i] + c[i])
