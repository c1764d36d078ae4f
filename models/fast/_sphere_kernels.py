"""Numba kernels of the sphere's scalar series and tangent basis, one factor of one state
(``models/manifolds/_series.py`` and ``sphere.py``; the verbs that use them are in
``_manifold_kernels``)."""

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
