"""Numba kernels of eta, the tanh MLP, with its analytic Jacobian along a frame (``flow.mlp_jvp``).

Layout: the value and the k frame directions of one evaluation travel together as rows
("lanes") of one (g (1 + k), units) matrix per layer, and the g evaluations of a group of states
one after the other: lane q (1 + k) the value of evaluation q, the next k lanes its directions.
A layer is one small matrix product lanes x W^T, computed in register tiles over the output
units (``_simd.tile``: each weight vector loaded once for up to 8 lanes), and the tanh of a
layer is one vectorised loop over each value lane (``tanh_into``: one exp each, by a
polynomial, with no libm call, so that it vectorises too); the direction lanes are scaled by
its derivative 1 - tanh^2, reused from their value.

``net`` is the tuple (w_in, b_in, w_hid, b_hid, w_out, b_out) of the weights transposed to
(fan_in, fan_out), the fan_out padded with zeros to U (the width) or P (n) units, each a
multiple of 8: w_in (n + 1, U), its last row multiplying t, b_in (U,), w_hid (layers, U, U),
b_hid (layers, U), w_out (U, P), b_out (n,).  Padded units stay 0 in the value lane and carry
zero weights onward, so they change nothing.  ``work`` is the tuple (za, a, b, zo) of
float64 (lanes, n), (lanes, U), (lanes, U) and (lanes, P), lanes >= g (1 + k).  A deliberate
difference from torch, at the rounding level: tanh is computed from one polynomial exp.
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
def _activate(h, g, m):
    """For each of the g evaluations in h (m lanes each): its value lane through tanh, its
    direction lanes through the derivative 1 - tanh^2 (the chain rule of ``flow.mlp_jvp``), 8
    units at a time in registers (``_simd.activate8``)."""
    for q in range(g):
        for o in range(0, h.shape[1], 8):
            activate8(h, o, q * m, m)


@njit(cache=True, fastmath={"contract"}, inline="always")
def mlp_jvp(net, t, g, k, work):
    """eta(z_q, t) and D_z eta(z_q, t) along the frame dz_q (k, n) of g evaluations at once
    (``flow.mlp_jvp``): za's rows q (1 + k) hold z_q and the next k rows dz_q; zo's same rows
    receive eta(z_q, t) - b_out (value row; add b_out) and the k derivative rows.

    The g evaluations share every layer's pass over the weights (``dense`` over g (1 + k)
    lanes), each lane still the same sum in the same order as alone: grouping changes no bit
    of the result."""
    w_in, b_in, w_hid, b_hid, w_out, _ = net
    za, a, b, zo = work
    n = za.shape[1]
    m = k + 1
    nl = g * m
    dense(w_in, n, za, nl, a)
    for q in range(g):
        r = q * m
        for o in range(a.shape[1]):
            a[r, o] += t * w_in[n, o] + b_in[o]
    for h in range(w_hid.shape[0]):
        _activate(a, g, m)
        dense(w_hid[h], a.shape[1], a, nl, b)
        for q in range(g):
            r = q * m
            for o in range(b.shape[1]):
                b[r, o] += b_hid[h, o]
        a, b = b, a
    _activate(a, g, m)
    dense(w_out, a.shape[1], a, nl, zo)
