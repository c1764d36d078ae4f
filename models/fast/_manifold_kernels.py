"""Numba kernels of the manifold verbs and their differentials, on one state.

Each mirrors a torch function of ``models/manifolds`` (named in its docstring): the same
formulas, series/closed-form branches and thresholds, so the results agree to float64 rounding.
A manifold is a *layout*: per factor its type (``EUCLID``, ``SPHERE``, ``SPD``: SPD(2), whose
kernels are ``_spd_kernels``, or ``SPDN``: SPD(n) for n != 2, ``_spdn_kernels``), first ambient
coordinate and number of coordinates (``ftype, fstart, fsize``), and for ``tangent_basis``
the intrinsic dimensions ``fdim``.  A frame is a (k, n) array of k directional derivatives;
products carry the full frame through every factor, as ``Product._map_jvp`` does.

The verbs of every chart step (the series, ``expmap_jvp``, ``output_tangent_jvp_inplace``,
``chart_velocity_jvp_inplace``) are inlined into their caller by numba (``inline="always"``):
a call passes each array as some ten machine words and kept the values out of registers, and
the step is only a few hundred operations.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from ..manifolds import sphere
from . import _spd_kernels as spd
from . import _spdn_kernels as spdn
from . import _sphere_kernels as sphere_k
from ._sphere_kernels import (
    householder,
    householder_row,
    sphere_cos_sin2,
)

EUCLID = 0
SPHERE = 1
SPD = 2
SPDN = 3
CACHE_WIDTH = spd.SPD_CACHE  # a factor's row of the chart-step cache (a sphere uses 4)


TINY = np.finfo(np.float64).tiny
SQRT_TINY = math.sqrt(TINY)
# the torch path's float64 threshold, read from it so that the two cannot drift apart
LOG_SERIES_BELOW = sphere._LOG_SERIES_BELOW[torch.float64]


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
        elif ftype[f] == SPD:
            spd.basis_rows(a, row, out)
        elif ftype[f] == SPDN:
            spdn.basis_rows(a, spdn.matrix_size(m), row, out)
        else:
            sign, vv = householder(x, a, m)
            for r in range(m - 1):
                householder_row(x, a, m, r, sign, vv, 1.0, out[row + r])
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
        if ftype[f] == SPD:
            spd.logmap(a, x, y, out)
            continue
        if ftype[f] == SPDN:
            spdn.logmap(a, spdn.matrix_size(m), x, y, out)
            continue
        c, s2 = sphere_cos_sin2(x, y, a, m)
        if c < 0 and s2 < SQRT_TINY:  # cut locus: pi times the first tangent basis row
            sign, vv = householder(x, a, m)
            householder_row(x, a, m, 0, sign, vv, math.pi, out)
            continue
        if s2 < LOG_SERIES_BELOW and c > 0:
            ratio = 1 + s2 * (1 / 6 + s2 * (3 / 40 + s2 * (5 / 112 + s2 * 35 / 1152)))
        else:
            s = math.sqrt(max(s2, TINY))
            ratio = math.atan2(s, c) / s
        for i in range(a, a + m):
            out[i] = ratio * (y[i] - c * x[i])


@njit(cache=True)
def unit_log(ftype, fstart, fsize, x, y, out):
    """out <- Log_x(y) / |Log_x(y)| (0 where x = y), and returns |Log_x(y)|
    (``field.canonical_field``)."""
    logmap(ftype, fstart, fsize, x, y, out)
    r = safe_norm(out)
    nrm = r if r > 0 else 1.0
    for i in range(out.shape[0]):
        out[i] = out[i] / nrm
    return r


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
        elif ftype[f] == SPD:
            d = spd.dist(a, x, y)
        elif ftype[f] == SPDN:
            d = spdn.dist(a, spdn.matrix_size(m), x, y)
        else:
            c, s2 = sphere_cos_sin2(x, y, a, m)
            d = math.atan2(math.sqrt(max(s2, TINY)), c)
        acc += d * d
        single = d
    if not product:
        return single
    return math.sqrt(acc) if acc > TINY else 0.0


@njit(cache=True)
def proju_inplace(ftype, fstart, fsize, x, v):
    """v <- proju_x(v) (``Sphere.proju``, ``SPD.proju``; identity on Euclidean factors)."""
    for f in range(ftype.shape[0]):
        if ftype[f] == EUCLID:
            continue
        a = fstart[f]
        if ftype[f] == SPD:
            spd.proju(a, v)
            continue
        if ftype[f] == SPDN:
            spdn.proju(a, spdn.matrix_size(fsize[f]), v)
            continue
        m = fsize[f]
        xv = 0.0
        for i in range(a, a + m):
            xv += x[i] * v[i]
        for i in range(a, a + m):
            v[i] = v[i] - xv * x[i]


# --- differentials (manifolds: expmap_jvp / chart_map_jvp, proju_jvp, chart_velocity_jvp) ------
@njit(cache=True, inline="always")
def expmap_jvp(ftype, fstart, fsize, c, w, dc, dw, z, dz, cache):
    """z = Exp_c(w) and dz along the frames dc, dw; cache[f]: ``sphere_k.expmap_jvp``'s on a
    sphere (``spd.expmap_jvp``'s on SPD(2), ``spdn.expmap_jvp``'s on SPD(n))."""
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
        if ftype[f] == SPD:
            spd.expmap_jvp(a, c, w, dc, dw, z, dz, cache, f)
            continue
        if ftype[f] == SPDN:
            spdn.expmap_jvp(a, spdn.matrix_size(fsize[f]), c, w, dc, dw, z, dz, cache[f])
            continue
        sphere_k.expmap_jvp(a, fsize[f], c, w, dc, dw, z, dz, cache, f)


@njit(cache=True, inline="always")
def output_tangent_jvp_inplace(ftype, fstart, fsize, x, v, dx, dv):
    """(v, dv) <- (T_x(v), its derivative along the frames dx, dv) (``output_tangent_jvp``:
    proju_x on spheres, the identity on Euclidean factors, G sym(E) G^T on SPD)."""
    for f in range(ftype.shape[0]):
        if ftype[f] == EUCLID:
            continue
        a = fstart[f]
        if ftype[f] == SPD:
            spd.output_tangent_jvp(a, x, v, dx, dv)
            continue
        if ftype[f] == SPDN:
            spdn.output_tangent_jvp(a, spdn.matrix_size(fsize[f]), x, v, dx, dv)
            continue
        sphere_k.output_tangent_jvp(a, fsize[f], x, v, dx, dv)


@njit(cache=True, inline="always")
def chart_velocity_jvp_inplace(ftype, fstart, fsize, c, w, xi, dc, dw, dxi, cache):
    """(xi, dxi) <- F = D Log_c(Exp_c(w))[xi] and its derivative (``Sphere.chart_velocity_jvp``;
    the identity on Euclidean factors; ``SPD.chart_velocity_jvp``).  ``cache`` from
    ``expmap_jvp`` at (c, w)."""
    for f in range(ftype.shape[0]):
        if ftype[f] == EUCLID:
            continue
        a = fstart[f]
        if ftype[f] == SPD:
            spd.chart_velocity_jvp(a, w, xi, dc, dw, dxi, cache, f)
            continue
        if ftype[f] == SPDN:
            spdn.chart_velocity_jvp(a, spdn.matrix_size(fsize[f]), w, xi, dc, dw, dxi, cache[f])
            continue
        sphere_k.chart_velocity_jvp(a, fsize[f], c, w, xi, dc, dw, dxi, cache, f)
