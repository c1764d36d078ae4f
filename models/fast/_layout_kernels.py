"""A model as two flat arrays, and the kernels' work arrays as one: cheap to hand to numba.

A call into numba unboxes every array argument (~0.15 us each); the model as nested tuples of
some 30 arrays cost ~4 us a call, a fifth of a query.  ``pack`` (Python, at compile_field)
lays the model out as ``fp`` (float64: weights, RBF parameters, y*, attractor) and ``ip``
(int64: sizes, flags and the three manifold layouts); ``unpack`` (numba) rebuilds the tuples
that ``_field_kernels`` documents as views into them, for free.  ``carve`` does the same for
one preallocated float64 work buffer of ``work_size`` elements (held per thread by
``FastField``, so that no query allocates).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import _spdn_kernels as spdn
from ._manifold_kernels import CACHE_WIDTH, SPDN
from ._mlp_kernels import padded
from ._simd import VEC

# ip header: n, d, has_flow, n_charts, steps, rk4, U, hidden, P, F, MF, product,
# centres, OF, project, the chart-step cache's row width, the group size G; then the layouts
# (flow: ftype, fstart, fsize, fdim; magnitude and output: ftype, fstart, fsize)
_HEADER = 17
# MLP lanes a group of states fills: with AVX2 (16 vector registers of 4 doubles) batches
# gained with the group up to about 40 lanes, little beyond (14 states on S^2, 6 on R^3 x S^3,
# 10 on SPD(2)); with AVX-512 (32 of 8) they go on gaining to about 170 (56, 24 and 42 states:
# R^3 x S^3 about 1.2x over 42 lanes, S^2 and SPD(2) about 1.08x). bench/bench_groups.py;
# docs/performance.md, "Groups on AVX-512"
GROUP_LANES = 168 if VEC == 8 else 42


def group_size(d: int) -> int:
    """States whose chart steps run in lock step, their MLP evaluations in one pass: about
    ``GROUP_LANES`` lanes of 1 + d (a value and d frame directions each), at least 1."""
    return max(1, round(GROUP_LANES / (1 + d)))


def cache_width(ftype, fsize) -> int:
    """The chart-step cache's row width for a flow layout: CACHE_WIDTH, or an SPD(n) row."""
    return max([CACHE_WIDTH] + [spdn.cache_width(spdn.matrix_size(m))
                                for t, m in zip(ftype, fsize, strict=True) if t == SPDN])


def pack(n, flow_layout, fdim, has_flow, net, charts, y_star, mag, out_layout, project, group):
    """(fp, ip, y_star slice of fp) for ``unpack``; arguments as ``FastField`` builds them,
    ``group`` the group size G (``group_size``)."""
    (mt, ms, mz), product, centers, sigma, rbf_w, speed, kappa_max, goal_radius, att = mag
    net = _transposed(net)
    d = int(fdim.sum())
    head = [n, d, int(has_flow), *charts, net[0].shape[1], net[2].shape[0], net[5].shape[1],
            len(fdim), len(mt), int(product), centers.shape[0], len(out_layout[0]),
            int(project), cache_width(flow_layout[0], flow_layout[2]), int(group)]
    ip = np.concatenate([np.array(head, np.int64), *flow_layout, fdim, mt, ms, mz,
                         *out_layout]).astype(np.int64)
    parts = [*net, y_star, centers, sigma, rbf_w,
             np.array([speed, kappa_max, goal_radius]), att]
    fp = np.concatenate([np.ravel(p).astype(np.float64) for p in parts])
    y0 = sum(p.size for p in parts[:6])
    return fp, ip, slice(y0, y0 + n)


def _transposed(net):
    """The torch-layout network as ``_mlp_kernels`` wants it (its docstring): transposed,
    fan_out padded to a multiple of 8; in the order ``unpack`` reads them (b_out, of n
    elements, before the padded w_out)."""
    w_in, b_in, w_hid, b_hid, w_out, b_out = net
    width, n = b_in.shape[0], b_out.shape[0]
    u, p = padded(width), padded(n)
    wi = np.zeros((n + 1, u))
    wi[:, :width] = w_in.T
    bi = np.zeros(u)
    bi[:width] = b_in
    wh = np.zeros((w_hid.shape[0], u, u))
    wh[:, :width, :width] = np.transpose(w_hid, (0, 2, 1))
    bh = np.zeros((w_hid.shape[0], u))
    bh[:, :width] = b_hid
    wo = np.zeros((u, p))
    wo[:width, :n] = w_out.T
    return wi, bi, wh, bh, b_out, wo


@njit(cache=True)
def _take(a, off, rows, cols):
    return a[off:off + rows * cols].reshape((rows, cols)), off + rows * cols


@njit(cache=True)
def _ints(ip, off, m):
    return ip[off:off + m], off + m


@njit(cache=True)
def unpack(fp, ip):
    """The (psi, mag, output) tuples of ``_field_kernels`` as views into fp and ip."""
    n, has_flow, n_charts, steps, rk4, width, hidden, pn = ip[0], ip[2], ip[3], ip[4], ip[5], \
        ip[6], ip[7], ip[8]
    nf, nm, product, n_c, no, project = ip[9], ip[10], ip[11], ip[12], ip[13], ip[14]
    o = _HEADER
    ft, o = _ints(ip, o, nf)
    fs, o = _ints(ip, o, nf)
    fz, o = _ints(ip, o, nf)
    fdim, o = _ints(ip, o, nf)
    mt, o = _ints(ip, o, nm)
    ms, o = _ints(ip, o, nm)
    mz, o = _ints(ip, o, nm)
    ot, o = _ints(ip, o, no)
    os_, o = _ints(ip, o, no)
    oz, o = _ints(ip, o, no)
    w_in, f = _take(fp, 0, n + 1, width)
    b_in, f = _take(fp, f, 1, width)
    w_hid = fp[f:f + hidden * width * width].reshape((hidden, width, width))
    b_hid, f = _take(fp, f + hidden * width * width, hidden, width)
    b_out, f = _take(fp, f, 1, n)
    w_out, f = _take(fp, f, width, pn)
    y_star, f = _take(fp, f, 1, n)
    centers, f = _take(fp, f, n_c, n)
    sigma, f = _take(fp, f, 1, n_c)
    rbf_w, f = _take(fp, f, 1, n_c)
    net = (w_in, b_in[0], w_hid, b_hid, w_out, b_out[0])
    psi = ((ft, fs, fz), fdim, has_flow != 0, net, (n_charts, steps, rk4 != 0), y_star[0])
    mag = ((mt, ms, mz), product != 0, centers, sigma[0], rbf_w[0], fp[f], fp[f + 1],
           fp[f + 2], fp[f + 3:f + 3 + n])
    return psi, mag, ((ot, os_, oz), project != 0)


def work_size(ip) -> int:
    """Float64 elements of the work buffer of ``carve``."""
    n, d, width, pn, nf, cw, g = (int(ip[i]) for i in (0, 1, 6, 8, 9, 15, 16))
    lanes = g * (d + 1)
    return lanes * (n + 2 * width + pn) + g * (nf * cw + 5 * (1 + d) * n + 2 * d * n) \
        + d * n + n + d * d + d + 2 * n


@njit(cache=True)
def carve(work, ip):
    """(gw, ex, jex, fy, lg, mat, beta, u, v) of ``_field_kernels.velocity_batch`` as views into
    ``work``: gw = (za3, cache, blk, flat, mlp work) and ex, jex with a leading axis of the G
    states of a group, the rest one state's at a time."""
    n, d, width, pn, nf, cw, g = ip[0], ip[1], ip[6], ip[8], ip[9], ip[15], ip[16]
    m = d + 1
    za, o = _take(work, 0, g * m, n)
    a, o = _take(work, o, g * m, width)
    b, o = _take(work, o, g * m, width)
    zo, o = _take(work, o, g * m, pn)
    cache = work[o:o + g * nf * cw].reshape((g, nf, cw))
    o += g * nf * cw
    # per state: c, w, inc, wt, acc, each with its frame, as (5, 1 + d, n) and (5, (1 + d) n)
    flat = work[o:o + g * 5 * m * n].reshape((g, 5, m * n))
    o += g * 5 * m * n
    ex = work[o:o + g * d * n].reshape((g, d, n))
    o += g * d * n
    jex = work[o:o + g * d * n].reshape((g, d, n))
    o += g * d * n
    fy, o = _take(work, o, d, n)
    lg, o = _take(work, o, 1, n)
    mat, o = _take(work, o, d, d)
    beta, o = _take(work, o, 1, d)
    uv, o = _take(work, o, 2, n)
    gw = (za.reshape((g, m, n)), cache, flat.reshape((g, 5, m, n)), flat, (za, a, b, zo))
    return gw, ex, jex, fy, lg[0], mat, beta[0], uv[0], uv[1]
