"""Small dense kernels for ``_spdn_kernels``: n x n symmetric blocks of a state, products,
congruences, Cholesky, and the first two divided differences of exp without cancellation
(the formulas in ``_spdn_kernels``' docstring)."""

from __future__ import annotations

import math

from numba import njit

NAN = math.nan
SINHC_SERIES_BELOW = 1e-2  # d^2 below which sinh(d)/d is its series (error < d^12 / 13!)
F2_SERIES_BELOW = 5e-2  # eigenvalue spread below which exp[a, b, c] is its series
_INV_FACT = tuple(1.0 / math.factorial(k + 2) for k in range(9))


@njit(cache=True)
def read_sym(v, a, n, out):
    """out <- sym(X) of the factor's n x n block of v (row-major from a)."""
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (v[a + i * n + j] + v[a + j * n + i])


@njit(cache=True)
def write_sym(m, v, a, n):
    """The factor's block of v <- sym(m), both off-diagonal entries equal bit for bit."""
    for i in range(n):
        for j in range(i, n):
            s = 0.5 * (m[i, j] + m[j, i])
            v[a + i * n + j] = s
            v[a + j * n + i] = s


@njit(cache=True)
def symmetrise(m):
    """m <- sym(m) in place."""
    n = m.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            t = 0.5 * (m[i, j] + m[j, i])
            m[i, j] = t
            m[j, i] = t


@njit(cache=True)
def mm(x, y, out, tx=False, ty=False):
    """out <- op(x) op(y), op the transpose where asked."""
    n = out.shape[0]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += (x[k, i] if tx else x[i, k]) * (y[j, k] if ty else y[k, j])
            out[i, j] = acc


@njit(cache=True)
def cong(g, s, tmp, out):
    """out <- g s g^T, through tmp."""
    mm(g, s, tmp)
    mm(tmp, g, out, ty=True)


@njit(cache=True)
def cong_t(u, s, tmp, out):
    """out <- u^T s u, through tmp."""
    mm(u, s, tmp, tx=True)
    mm(tmp, u, out)


@njit(cache=True)
def lsym(lo, s, out):
    """out <- L S + S L^T for symmetric S."""
    n = out.shape[0]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += lo[i, k] * s[k, j] + s[i, k] * lo[j, k]
            out[i, j] = acc


@njit(cache=True)
def chol(s, g, gi):
    """(G, G^-1) of S = G G^T, both lower triangular; NaN everywhere where S is not
    numerically positive definite (``SPD._factor``)."""
    n = s.shape[0]
    g[:, :] = 0.0
    gi[:, :] = 0.0
    for j in range(n):
        d = s[j, j]
        for k in range(j):
            d -= g[j, k] * g[j, k]
        if not d > 0:
            g[:, :] = NAN
            gi[:, :] = NAN
            return
        g[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            t = s[i, j]
            for k in range(j):
                t -= g[i, k] * g[j, k]
            g[i, j] = t / g[j, j]
    for j in range(n):  # G^-1 column by column, forward substitution
        gi[j, j] = 1.0 / g[j, j]
        for i in range(j + 1, n):
            t = 0.0
            for k in range(j, i):
                t -= g[i, k] * gi[k, j]
            gi[i, j] = t / g[i, i]


@njit(cache=True)
def frame_l(gi, dx, k, a, n, tmp, tmp2, lo):
    """L = G^-1 dG = Phi(G^-1 sym(dX) G^-T) along frame row k: the lower triangle, half the
    diagonal (``SPD._frame_parts``)."""
    read_sym(dx[k], a, n, tmp)
    cong(gi, tmp, tmp2, lo)
    for i in range(n):
        lo[i, i] *= 0.5
        for j in range(i + 1, n):
            lo[i, j] = 0.0


# --- divided differences of exp ------------------------------------------------------------------
@njit(cache=True)
def exp_dd1(x, y):
    """exp[x, y] = (e^x - e^y) / (x - y), e^x at x = y."""
    d = 0.5 * (x - y)
    s = d * d
    if s < SINHC_SERIES_BELOW:
        sinhc = ((((s / 39916800 + 1 / 362880) * s + 1 / 5040) * s + 1 / 120) * s
                 + 1 / 6) * s + 1.0
    else:
        sinhc = math.sinh(d) / d
    return math.exp(0.5 * (x + y)) * sinhc


@njit(cache=True)
def exp_dd2(x, y, z):
    """exp[x, y, z], symmetric in its arguments (the module docstring)."""
    hi, mid, lo = x, y, z
    if hi < mid:
        hi, mid = mid, hi
    if mid < lo:
        mid, lo = lo, mid
        if hi < mid:
            hi, mid = mid, hi
    if hi - lo >= F2_SERIES_BELOW:
        return (exp_dd1(hi, mid) - exp_dd1(mid, lo)) / (hi - lo)
    u, v = hi - lo, mid - lo
    acc, hk, vk = 0.0, 0.0, 1.0  # h_k(u, v) = u h_(k-1) + v^k
    for k in range(9):
        hk = u * hk + vk
        vk *= v
        acc += hk * _INV_FACT[k]
    return math.exp(lo) * acc
