"""Numba kernels of SPD(n) for n != 2 (``models/manifolds/spd.py``), one factor of one state.

SPD(2) has its closed forms (``_spd_kernels``); these are the same verbs for any n, by the
eigendecomposition A = U diag(l) U^T of the chart coordinates A = G^-1 W G^-T (symmetric, so
``eigh``'s U is orthogonal to rounding however close the eigenvalues are).  In that basis the
exponential and its derivatives are Hadamard products (Daleckii-Krein):

    e^A = U diag(e^l) U^T,   Dexp(A)[H] = U (F1 o H') U^T,   H' = U^T H U,
    D^2exp(A)[H, K] = U M U^T,   M_ij = sum_k F2_ikj (H'_ik K'_kj + K'_ik H'_kj),

with F1_ij = exp[l_i, l_j] and F2_ikj = exp[l_i, l_k, l_j], the first and second divided
differences of exp.  They are smooth in the eigenvalues, so the results are continuous where
eigenvalues coincide (W = 0 at every chart's start, the goal 100 I) although U is not unique
there.  The solve Dexp(A)[Y] = H that the torch path does on Sym(n) in the Frobenius basis is
here Y' = H' / F1, entry by entry (F1 > 0).  The torch path computes the same maps by
``matrix_exp`` of block-triangular matrices; both are accurate to float64 rounding, so they
agree to ~1e-13 (``tests/models/test_fast_spd.py``).

Divided differences without cancellation: exp[a, b] = e^((a+b)/2) sinh(d)/d with d = (a-b)/2
(a series for small d); exp[a, b, c] with a >= b >= c is (exp[a, b] - exp[b, c]) / (a - c)
when a - c >= ``_dense_kernels.F2_SERIES_BELOW``, else e^c sum_k h_k(a-c, b-c) / (k+2)!,
h_k the complete homogeneous polynomial (u^k + u^(k-1) v + ... + v^k), to k = 8 (truncation
below 1e-18).

A factor's row of the chart-step cache (``cache_width(n)`` floats): G, G^-1, A, U (n x n each),
l (n), F1 (n x n), F2 (n^3), then ``SCRATCH`` n x n matrices: the temporaries of Exp and of
the chart velocity.  What still allocates: ``eigh`` (once a chart step), the output frame
(once a step) and Log, dist and the request check (once a query).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._dense_kernels import (
    chol,
    cong,
    cong_t,
    exp_dd1,
    exp_dd2,
    frame_l,
    lsym,
    mm,
    read_sym,
    symmetrise,
    write_sym,
)
from ._spd_kernels import NAN, PD_FLOOR, RSQRT2

SCRATCH = 12  # temporaries of chart_velocity_jvp, the most of any chart-step kernel


def cache_width(n: int) -> int:
    """Floats of a factor's row of the chart-step cache (the module docstring's layout)."""
    return (5 + SCRATCH) * n * n + n + n ** 3


@njit(cache=True, inline="always")
def matrix_size(m):
    """n of an SPD(n) factor of m = n^2 coordinates."""
    return int(math.sqrt(m) + 0.5)


@njit(cache=True)
def eigen_parts(am, u, lam, f1, f2):
    """u, lam <- the eigendecomposition of A (``eigh``); f1, f2 <- exp's divided differences
    of the eigenvalues (views of the cache row, ``views``)."""
    n = am.shape[0]
    lam[:], u[:, :] = np.linalg.eigh(am)
    for i in range(n):
        for j in range(n):
            f1[i, j] = exp_dd1(lam[i], lam[j])
            for k in range(n):
                f2[i, k, j] = exp_dd2(lam[i], lam[k], lam[j])


@njit(cache=True)
def views(row, n):
    """(G, G^-1, A, U, l, F1, F2, scratch (SCRATCH, n, n)) of a factor's cache row."""
    nn = n * n
    o = 5 * nn + n + nn * n
    return (row[:nn].reshape((n, n)), row[nn:2 * nn].reshape((n, n)),
            row[2 * nn:3 * nn].reshape((n, n)), row[3 * nn:4 * nn].reshape((n, n)),
            row[4 * nn:4 * nn + n], row[4 * nn + n:5 * nn + n].reshape((n, n)),
            row[5 * nn + n:o].reshape((n, n, n)),
            row[o:o + SCRATCH * nn].reshape((SCRATCH, n, n)))


@njit(cache=True)
def dexp(u, f1, h, tmp, tmp2, out, inverse=False):
    """out <- Dexp(A)[H] = U (F1 o U^T H U) U^T, or its inverse (F1 divides)."""
    cong_t(u, h, tmp, tmp2)
    n = out.shape[0]
    for i in range(n):
        for j in range(n):
            tmp2[i, j] = tmp2[i, j] / f1[i, j] if inverse else tmp2[i, j] * f1[i, j]
    cong(u, tmp2, tmp, out)


@njit(cache=True)
def d2exp(u, f2, h, k, sc, out):
    """out <- D^2exp(A)[H, K] = U M U^T, M_ij = sum_m F2_imj (H'_im K'_mj + K'_im H'_mj);
    sc: 4 scratch matrices."""
    n = out.shape[0]
    tmp, hp, kp, m = sc[0], sc[1], sc[2], sc[3]
    cong_t(u, h, tmp, hp)
    cong_t(u, k, tmp, kp)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for q in range(n):
                acc += f2[i, q, j] * (hp[i, q] * kp[q, j] + kp[i, q] * hp[q, j])
            m[i, j] = acc
    cong(u, m, tmp, out)


@njit(cache=True)
def frame_parts(gi, am, dc, dw, k, a, n, s, t, lo, da):
    """lo <- L = G^-1 dG and da <- dA = G^-1 dW G^-T - (L A + A L^T) along frame row k
    (``SPD._frame_parts``); s, t scratch."""
    frame_l(gi, dc, k, a, n, s, t, lo)
    read_sym(dw[k], a, n, s)
    cong(gi, s, t, da)
    lsym(lo, am, s)
    da -= s


# --- the factor's verbs (SPD's methods of the same names) ---------------------------------------
@njit(cache=True)
def basis_rows(a, n, row, out):
    """``sym_basis``: E_ii, then (E_ij + E_ji)/sqrt 2 for i < j, into rows from ``row``."""
    for i in range(n):
        out[row + i, a + i * n + i] = 1.0
    r = row + n
    for i in range(n):
        for j in range(i + 1, n):
            out[r, a + i * n + j] = RSQRT2
            out[r, a + j * n + i] = RSQRT2
            r += 1


@njit(cache=True)
def proju(a, n, v):
    """v <- sym(v) on the factor (``SPD.proju``)."""
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (v[a + i * n + j] + v[a + j * n + i])
            v[a + i * n + j] = s
            v[a + j * n + i] = s


@njit(cache=True)
def _whitened_eigs(a, n, x, y):
    """(l, U, G) of P = sym(G^-1 Y G^-T), X = G G^T (``SPD.logmap`` / ``dist``)."""
    buf = np.empty((5, n, n))
    s, t, g, gi, p = buf[0], buf[1], buf[2], buf[3], buf[4]
    read_sym(x, a, n, s)
    chol(s, g, gi)
    read_sym(y, a, n, s)
    cong(gi, s, t, p)
    symmetrise(p)
    if not np.isfinite(p).all():
        return np.full(n, NAN), p, g
    lam, q = np.linalg.eigh(p)
    return lam, q, g


@njit(cache=True)
def logmap(a, n, x, y, out):
    """Log_X(Y) = G logm(G^-1 Y G^-T) G^T (``SPD.logmap``), NaN where not positive definite."""
    lam, q, g = _whitened_eigs(a, n, x, y)
    lq = np.empty((n, n))
    for j in range(n):
        lj = math.log(lam[j]) if lam[j] > 0 else NAN
        for i in range(n):
            lq[i, j] = q[i, j] * lj
    m, t, r = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    mm(lq, q, m, ty=True)
    cong(g, m, t, r)
    write_sym(r, out, a, n)


@njit(cache=True)
def dist(a, n, x, y):
    """|log eig(G^-1 Y G^-T)| (``SPD.dist``; 0 below float64's tiny)."""
    lam, _, _ = _whitened_eigs(a, n, x, y)
    n2 = 0.0
    for j in range(n):
        lj = math.log(lam[j]) if lam[j] > 0 else NAN
        n2 += lj * lj
    return math.sqrt(n2) if n2 > 2.2250738585072014e-308 else 0.0


@njit(cache=True)
def normalise(xs, s, a, n, atol, out):
    """out[s] <- sym(xs[s]) on the factor; False where ``SPD.check_point`` refuses it: not
    symmetric (|X - X^T| over 1 + max |X_ij| beyond atol) or not positive definite (smallest
    eigenvalue at most PD_FLOOR times the largest in magnitude)."""
    x = xs[s]
    big, asym = 0.0, 0.0
    for i in range(n):
        for j in range(n):
            big = max(big, abs(x[a + i * n + j]))
            asym = max(asym, abs(x[a + i * n + j] - x[a + j * n + i]))
    if asym / (1.0 + big) > atol:
        return False
    m = np.empty((n, n))
    read_sym(x, a, n, m)
    lam = np.linalg.eigvalsh(m)
    if not lam[0] > PD_FLOOR * abs(lam[n - 1]):
        return False
    write_sym(m, out[s], a, n)
    return True


@njit(cache=True)
def expmap_jvp(a, n, c, w, dc, dw, z, dz, row):
    """z = Exp_C(W) = G e^A G^T, A = G^-1 W G^-T, and dz = G (L e^A + e^A L^T + Dexp(A)[dA])
    G^T along the frames, dA = G^-1 dW G^-T - (L A + A L^T) (``SPD.chart_map_jvp``); fills
    the cache row for ``chart_velocity_jvp``."""
    g, gi, am, u, lam, f1, f2, sc = views(row, n)
    s, t, e, lo, da, out, t2 = sc[0], sc[1], sc[2], sc[3], sc[4], sc[5], sc[6]
    read_sym(c, a, n, s)
    chol(s, g, gi)
    read_sym(w, a, n, s)
    cong(gi, s, t, am)
    symmetrise(am)
    if not np.isfinite(am).all():  # C off SPD: NaN out, as the torch path
        u[:, :] = NAN
        f1[:, :] = NAN
        f2[:, :, :] = NAN
        z[a:a + n * n] = NAN
        dz[:, a:a + n * n] = NAN
        return
    eigen_parts(am, u, lam, f1, f2)
    for i in range(n):
        for j in range(n):
            s[i, j] = u[i, j] * math.exp(lam[j])
    mm(s, u, e, ty=True)
    cong(g, e, t, out)
    write_sym(out, z, a, n)
    for k in range(dc.shape[0]):
        frame_parts(gi, am, dc, dw, k, a, n, s, t, lo, da)
        dexp(u, f1, da, t, t2, out)
        lsym(lo, e, s)
        out += s
        cong(g, out, t, s)
        write_sym(s, dz[k], a, n)


@njit(cache=True)
def output_tangent_jvp(a, n, x, v, dx, dv):
    """(v, dv) <- G sym(E) G^T at X = G G^T and G (L S + S L^T + sym(dE)) G^T along the
    frames, S = sym(E), E = v (``SPD.output_tangent_jvp``)."""
    buf = np.empty((7, n, n))
    s, t, g, gi, lo, m, r = buf[0], buf[1], buf[2], buf[3], buf[4], buf[5], buf[6]
    read_sym(x, a, n, s)
    chol(s, g, gi)
    read_sym(v, a, n, m)
    for k in range(dx.shape[0]):
        frame_l(gi, dx, k, a, n, s, t, lo)
        lsym(lo, m, r)
        read_sym(dv[k], a, n, s)
        r += s
        cong(g, r, t, s)
        write_sym(s, dv[k], a, n)
    cong(g, m, t, s)
    write_sym(s, v, a, n)


@njit(cache=True)
def chart_velocity_jvp(a, n, w, xi, dc, dw, dxi, row):
    """(xi, dxi) <- F = D Log_C(Exp_C(W))[xi] = G Y G^T, Dexp(A)[Y] = H = G^-1 xi G^-T, and
    dF = G (dY + L Y + Y L^T) G^T, dY = Dexp(A)^-1[dH - D^2exp(A)[dA, Y]],
    dH = G^-1 dxi G^-T - (L H + H L^T) (``SPD.chart_velocity_jvp``); the cache row from
    ``expmap_jvp`` at (C, W)."""
    g, gi, am, u, _, f1, f2, sc = views(row, n)
    s, t, h, y, lo, da, rhs, out = sc[0], sc[1], sc[2], sc[3], sc[4], sc[5], sc[6], sc[7]
    t2 = sc[8]
    read_sym(xi, a, n, s)
    cong(gi, s, t, h)
    dexp(u, f1, h, t, t2, y, inverse=True)
    for k in range(dc.shape[0]):
        frame_parts(gi, am, dc, dw, k, a, n, s, t, lo, da)
        read_sym(dxi[k], a, n, s)
        cong(gi, s, t, rhs)
        lsym(lo, h, s)
        rhs -= s
        d2exp(u, f2, da, y, sc[8:], s)
        rhs -= s
        dexp(u, f1, rhs, t, t2, out, inverse=True)
        lsym(lo, y, s)
        out += s
        cong(g, out, t, s)
        write_sym(s, dxi[k], a, n)
    cong(g, y, t, s)
    write_sym(s, xi, a, n)
