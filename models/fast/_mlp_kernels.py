"""Numba kernels of eta, the tanh MLP, with its analytic Jacobian along a frame (``flow.mlp_jvp``).

``net`` is the tuple (w_in, b_in, w_hid, b_hid, w_out, b_out): weights (fan_out, fan_in) as in
torch, w_in's last column multiplying t, the hidden layers stacked (layers, width, width).
``work`` is the tuple (h, a, dh, da, g) of per-call buffers ((width,), (width,), (k, width),
(k, width), (width,)).  Two deliberate differences from torch, both at the rounding level: the
dot products may be reassociated (vectorised), and tanh is computed from one exp.
"""

from __future__ import annotations

import math

from numba import njit

# reassociated sums vectorise; the result differs from torch's only by the rounding of the sums
_FAST = {"reassoc", "contract", "nsz", "arcp"}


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


@njit(cache=True, fastmath=_FAST)
def mlp_jvp(net, z, t, dz, e, de, work):
    """e = eta(z, t), de = D_z eta along dz (k, n) (``flow.mlp_jvp``).  One function, not a
    layer helper per step: the helpers measured 15% slower (fewer loops fused)."""
    w_in, b_in, w_hid, b_hid, w_out, b_out = net
    h, h2, dh, dh2, g = work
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
    for layer in range(w_hid.shape[0] + 1):  # the hidden layers, then the output layer
        for o in range(width):
            a = tanh(h[o])
            h2[o] = a
            g[o] = 1.0 - a * a
        for k in range(kd):
            for i in range(width):
                dh2[k, i] = g[i] * dh[k, i]
        last = layer == w_hid.shape[0]
        w = w_out if last else w_hid[layer]
        b = b_out if last else b_hid[layer]
        y = e if last else h
        dy = de if last else dh
        for o in range(b.shape[0]):
            acc = 0.0
            for i in range(width):
                acc += h2[i] * w[o, i]
            y[o] = acc + b[o]
            for k in range(kd):
                acc = 0.0
                for i in range(width):
                    acc += dh2[k, i] * w[o, i]
                dy[k, o] = acc
