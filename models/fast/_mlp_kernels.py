"""Numba kernels of eta, the tanh MLP, with its analytic Jacobian along a frame (``flow.mlp_jvp``).

Layout: the value and the k frame directions of one evaluation travel together as the columns
("lanes") of one matrix per layer: L = 4, or a multiple of 8, >= k + 1 lanes (lane 0 the value,
lanes 1..k the directions, the rest zero), stored as (L / LB, units, LB) blocks, LB = 4 or 8.
A layer is then one small matrix product whose accumulators are the lanes in SIMD registers
(``_simd``: LB per output unit), and the tanh of a layer is one vectorised loop over its units
(``tanh_into``: one exp each, by a polynomial, with no libm call, so that it vectorises too).

``net`` is the tuple (w_in, b_in, w_hid, b_hid, w_out, b_out): weights (fan_out, fan_in) as in
torch, w_in's last column multiplying t, the hidden layers stacked (layers, width, width).
``work`` is the tuple (za, a, b, tmp, bits): lane blocks of n, width and width units, (2, width)
float64 and (width,) int64.  Two deliberate differences from torch, both at the rounding level: the
sums are reassociated (vectorised), and tanh is computed from one polynomial exp.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._simd import lane_row4, lane_row8, lane_scale4, lane_scale8

# reassociated sums vectorise; the result differs from torch's only by the rounding of the sums
_FAST = {"reassoc", "contract", "nsz", "arcp"}
LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: LN2_HI * k is exact for k < 2^11
LN2_LO = 1.90821492927058770002e-10


def lanes_for(k: int) -> tuple[int, int]:
    """(blocks, LB): the lane blocks for the value and k directions."""
    return (1, 4) if k + 1 <= 4 else ((k + 8) // 8, 8)


@njit(cache=True, fastmath={"contract"})
def tanh_into(x, out, bits):
    """out[:m] <- tanh(x[:m]), m = len(out) (out is not x), from one exp: 1 - 2 / (exp(2|x|)
    + 1), odd.

    exp(y), y = min(2|x|, 40) (tanh = 1 to float64 precision beyond 19): y = k ln2 + r with
    |r| <= ln2 / 2 (Cody-Waite), e^r by its Taylor series to r^13 (truncation < 5e-18
    relative), 2^k from its bit pattern.  Absolute error of tanh < 4e-16.  Compiled with FMA
    contraction only: the rounding steps must not be reassociated away."""
    m = out.shape[0]
    for o in range(m):
        y = min(2.0 * abs(x[o]), 40.0)
        kf = float(int(y * LOG2E + 0.5))  # y >= 0: truncation is floor
        r = (y - kf * LN2_HI) - kf * LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        out[o] = p * r + 1.0
        bits[o] = (int(kf) + 1023) << 52
    scale = bits.view(np.float64)
    for o in range(m):
        t = 1.0 - 2.0 / (out[o] * scale[o] + 1.0)
        out[o] = t if x[o] >= 0 else -t


@njit(cache=True)
def layer(w, nin, src, dst):
    """dst (blocks, rows of w, LB) <- w[:, :nin] @ src[:, :nin] in every lane block."""
    if src.shape[2] == 4:
        for o in range(w.shape[0]):
            lane_row4(w, o, nin, src[0], dst[0])
        return
    for blk in range(src.shape[0]):
        s, d = src[blk], dst[blk]
        for o in range(w.shape[0]):
            lane_row8(w, o, nin, s, d)


@njit(cache=True, fastmath=_FAST)
def _activate(h, tmp, bits):
    """h <- (tanh(h[:, 0]), tanh'(h[:, 0]) h[:, 1:]): the value lane through tanh, the
    direction lanes through its derivative 1 - tanh^2 (the chain rule of ``flow.mlp_jvp``)."""
    nb, width, lb = h.shape
    for o in range(width):
        tmp[0, o] = h[0, o, 0]
    tanh_into(tmp[0], tmp[1], bits)
    for blk in range(nb):
        hb = h[blk]
        for o in range(width):
            g = 1.0 - tmp[1, o] * tmp[1, o]
            if lb == 4:
                lane_scale4(hb, o, g)
            else:
                lane_scale8(hb, o, g)
    for o in range(width):
        h[0, o, 0] = tmp[1, o]


@njit(cache=True, fastmath=_FAST)
def mlp_jvp(net, z, t, dz, e, de, work):
    """e = eta(z, t), de = D_z eta along dz (k, n) (``flow.mlp_jvp``)."""
    w_in, b_in, w_hid, b_hid, w_out, b_out = net
    za, a, b, tmp, bits = work
    n = z.shape[0]
    kd = dz.shape[0]
    lb = za.shape[2]
    za[:, :, :] = 0.0  # [z | dz^T | 0] as lanes
    for i in range(n):
        za[0, i, 0] = z[i]
        for k in range(kd):
            za[(k + 1) // lb, i, (k + 1) % lb] = dz[k, i]
    layer(w_in, n, za, a)
    for o in range(a.shape[1]):
        a[0, o, 0] += t * w_in[o, n] + b_in[o]
    for h in range(w_hid.shape[0]):
        _activate(a, tmp, bits)
        layer(w_hid[h], a.shape[1], a, b)
        for o in range(b.shape[1]):
            b[0, o, 0] += b_hid[h, o]
        a, b = b, a
    _activate(a, tmp, bits)
    layer(w_out, a.shape[1], a, za)
    for o in range(n):
        e[o] = za[0, o, 0] + b_out[o]
        for k in range(kd):
            de[k, o] = za[(k + 1) // lb, o, (k + 1) % lb]
