"""Numba kernels of eta, the tanh MLP, with its analytic Jacobian along a frame (``flow.mlp_jvp``).

Layout: the value and the k frame directions of one evaluation travel together as the rows
("lanes") of one (1 + k, units) matrix per layer: lane 0 the value, lanes 1..k the directions.
A layer is one small matrix product lanes x W^T, computed in register tiles over the output
units (``_simd.tile``: each weight vector loaded once for up to 8 lanes), and the tanh of a
layer is one vectorised loop over the value lane (``tanh_into``: one exp each, by a
polynomial, with no libm call, so that it vectorises too); the direction lanes are scaled by
its derivative 1 - tanh^2, reused from the value.

``net`` is the tuple (w_in, b_in, w_hid, b_hid, w_out, b_out) of the weights transposed to
(fan_in, fan_out), the fan_out padded with zeros to U (the width) or P (n) units, each a
multiple of 8: w_in (n + 1, U), its last row multiplying t, b_in (U,), w_hid (layers, U, U),
b_hid (layers, U), w_out (U, P), b_out (n,).  Padded units stay 0 in the value lane and carry
zero weights onward, so they change nothing.  ``work`` is the tuple (za, a, b, zo) of
float64 (lanes, n), (lanes, U), (lanes, U) and (lanes, P).  A deliberate difference from
torch, at the rounding level: tanh is computed from one polynomial exp.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._simd import LANES_PER_TILE, activate8, tanh8, tile


def padded(units: int) -> int:
    """Units rounded up to the tile's multiple of 8."""
    return -(-units // 8) * 8


@njit(cache=True)
def tanh_into(x, out, bits):
    """out[:m] <- tanh(x[:m]), m = len(out) (out is not x), from one exp: 1 - 2 / (exp(2|x|)
    + 1), odd, 8 at a time in SIMD registers (``_simd.tanh8``).

    exp(y), y = min(2|x|, 40) (tanh = 1 to float64 precision beyond 19): y = k ln2 + r with
    |r| <= ln2 / 2 (Cody-Waite), e^r by its Taylor series to r^13 (truncation < 5e-18
    relative), 2^k from its bit pattern.  Absolute error of tanh < 4e-16.  Every step is a
    fused multiply-add or a single operation: nothing is reassociated.  bits: unused (an
    int64 scratch of the scalar version, kept in the signature); fewer than 8 go through a
    copy."""
    m = out.shape[0]
    if m < 8:
        xs = np.zeros(8)
        xs[:m] = x[:m]
        ts = np.empty(8)
        tanh8(xs, 0, ts)
        out[:] = ts[:m]
        return
    for o in range(0, m - 7, 8):
        tanh8(x, o, out)
    if m % 8:  # the last 8, overlapping: each element on its own, so recomputing is harmless
        tanh8(x, m - 8, out)


@njit(cache=True, inline="always")
def dense(wt, nin, src, nl, dst):
    """dst[:nl] <- src[:nl, :nin] @ wt[:nin]: one layer over nl lanes, in register tiles of
    32, 16 or 8 units, the widest the CPU's registers take (``_simd.tile``); wt's units
    (columns) are a multiple of 8."""
    units = wt.shape[1]
    o0 = 0
    while o0 < units:
        rem = units - o0
        nv = 4 if rem >= 32 and LANES_PER_TILE[2] else 2 if rem >= 16 and LANES_PER_TILE[1] else 1
        cap = LANES_PER_TILE[nv // 2]
        l0 = 0
        while l0 < nl:
            lg = min(cap, nl - l0)
            tile(wt, nin, o0, src, l0, lg, nv, dst)
            l0 += lg
        o0 += 8 * nv


@njit(cache=True, inline="always")
def _activate(h, nl):
    """h <- (tanh(h[0]), tanh'(h[0]) h[1:nl]): the value lane through tanh, the direction
    lanes through its derivative 1 - tanh^2 (the chain rule of ``flow.mlp_jvp``), 8 units at
    a time in registers (``_simd.activate8``)."""
    for o in range(0, h.shape[1], 8):
        activate8(h, o, nl)


@njit(cache=True, fastmath={"contract"}, inline="always")
def mlp_jvp(net, z, t, dz, e, de, work):
    """e = eta(z, t), de = D_z eta along dz (k, n) (``flow.mlp_jvp``)."""
    w_in, b_in, w_hid, b_hid, w_out, b_out = net
    za, a, b, zo = work
    n = z.shape[0]
    nl = dz.shape[0] + 1
    for i in range(n):  # [z; dz] as lanes
        za[0, i] = z[i]
    for k in range(nl - 1):
        for i in range(n):
            za[k + 1, i] = dz[k, i]
    dense(w_in, n, za, nl, a)
    for o in range(a.shape[1]):
        a[0, o] += t * w_in[n, o] + b_in[o]
    for h in range(w_hid.shape[0]):
        _activate(a, nl)
        dense(w_hid[h], a.shape[1], a, nl, b)
        for o in range(b.shape[1]):
            b[0, o] += b_hid[h, o]
        a, b = b, a
    _activate(a, nl)
    dense(w_out, a.shape[1], a, nl, zo)
    for o in range(n):
        e[o] = zo[0, o] + b_out[o]
    for k in range(nl - 1):
        for o in range(n):
            de[k, o] = zo[k + 1, o]
