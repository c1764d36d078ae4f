"""Numba kernels of SPD(2) (``models/manifolds/spd.py`` with ``_expm.py``'s 2 x 2 closed forms),
one factor of one state at a time.

A factor is 4 ambient coordinates from ``a`` (the matrix row-major).  Inside, a symmetric 2 x 2
matrix is a triple (p, q, r) = [[p, q], [q, r]] and a lower-triangular one (l0, l1, l2) =
[[l0, 0], [l1, l2]]; a triple is read as sym(X) (``sym_at``, the torch verbs symmetrise what
they read) and written with both off-diagonal entries equal (tangent vectors are symmetric
bit for bit).  The formulas are the torch ones written out: G the Cholesky factor of the base
point (NaN where it is not positive definite, as ``SPD._factor``), A = G^-1 W G^-T in the Log
chart, e^A = e^m (c0 I + c1 B) with the c_k by the same series below the same threshold
(so B = 0, every chart's start and the goal I, is exact), Dexp and D^2exp their derivatives,
F = G Y G^T with Dexp(A)[Y] = H solved on Sym(2) in the Frobenius-orthonormal basis E_00,
E_11, (E_01 + E_10)/sqrt 2 (``sym_basis``), and Log and dist from the closed-form eigenvalues
m +- rad of a 2 x 2 matrix (smallest one det / largest, no cancellation), with log's divided
difference by the series of atanh(t)/t where the eigenvalues (nearly) coincide.

Only n = 2: other n go to ``_spdn_kernels`` (``eigh`` and divided differences of exp).
"""

from __future__ import annotations

import math

import torch
from numba import njit

from ..manifolds import _expm, spd

SPD_CACHE = 16  # per SPD factor: G (3), G^-1 (3), A (3), e^m, c0..c3, B's diagonal (2)
# the torch path's float64 thresholds, read from it so that the two cannot drift apart
EXPM_SERIES_BELOW = _expm._SERIES_BELOW[torch.float64]
ATANH_SERIES_BELOW = spd._ATANH_SERIES_BELOW[torch.float64]
PD_FLOOR = spd._PD_FLOOR[torch.float64]
RSQRT2 = math.sqrt(0.5)
SQRT2 = math.sqrt(2.0)
NAN = math.nan


# --- 2 x 2 algebra ---------------------------------------------------------------------------
@njit(cache=True)
def sym_at(v, a):
    return v[a], 0.5 * (v[a + 1] + v[a + 2]), v[a + 3]


@njit(cache=True)
def put(v, a, p, q, r):
    v[a] = p
    v[a + 1] = q
    v[a + 2] = q
    v[a + 3] = r


@njit(cache=True)
def cong(l0, l1, l2, p, q, r):
    """L S L^T for lower-triangular L and symmetric S."""
    t = l1 * p + l2 * q
    return l0 * l0 * p, l0 * t, l1 * t + l2 * (l1 * q + l2 * r)


@njit(cache=True)
def lsym(l0, l1, l2, p, q, r):
    """L S + S L^T for lower-triangular L and symmetric S."""
    return 2.0 * l0 * p, l0 * q + l1 * p + l2 * q, 2.0 * (l1 * q + l2 * r)


@njit(cache=True)
def chol(p, q, r):
    """(G, G^-1) of [[p, q], [q, r]] = G G^T, both lower; NaN where it is not numerically
    positive definite (``SPD._factor``)."""
    g0 = math.sqrt(p) if p > 0 else NAN
    g1 = q / g0
    t = r - g1 * g1
    g2 = math.sqrt(t) if t > 0 else NAN
    return g0, g1, g2, 1.0 / g0, -g1 / (g0 * g2), 1.0 / g2


@njit(cache=True)
def frame_l(i0, i1, i2, dx, k, a):
    """L = G^-1 dG = Phi(G^-1 dX G^-T) along frame row k (lower triangle, half diagonal)."""
    s0, s1, s2 = sym_at(dx[k], a)
    s0, s1, s2 = cong(i0, i1, i2, s0, s1, s2)
    return 0.5 * s0, s1, 0.5 * s2


# --- e^A and its derivatives (_expm.py, n = 2) --------------------------------------------------
@njit(cache=True)
def exp_coeffs(p, q, r, cache, f):
    """cache[f, 9:16] <- e^m, c0, c1, c2, c3, B_00, B_11 of A = (p, q, r) = m I + B."""
    m = 0.5 * (p + r)
    b0 = p - m
    b2 = r - m
    s = max(b0 * b0 + q * q, 0.0)
    if s < EXPM_SERIES_BELOW:
        c0 = ((((1 / 3628800 * s + 1 / 40320) * s + 1 / 720) * s + 1 / 24) * s + 0.5) * s + 1.0
        c1 = ((((1 / 39916800 * s + 1 / 362880) * s + 1 / 5040) * s + 1 / 120) * s
              + 1 / 6) * s + 1.0
        c2 = ((((1 / 518918400 * s + 1 / 3991680) * s + 1 / 45360) * s + 1 / 840) * s
              + 1 / 30) * s + 1 / 3
        c3 = (((5 / 518918400 * s + 4 / 3991680) * s + 3 / 45360) * s + 2 / 840) * s + 1 / 30
    else:
        rr = math.sqrt(s)
        c0 = math.cosh(rr)
        c1 = math.sinh(rr) / rr
        c2 = (c0 - c1) / s
        c3 = (c1 - 3.0 * c2) / (2.0 * s)
    cache[f, 9] = math.exp(m)
    cache[f, 10], cache[f, 11], cache[f, 12], cache[f, 13] = c0, c1, c2, c3
    cache[f, 14], cache[f, 15] = b0, b2


@njit(cache=True)
def dexp(cache, f, h0, h1, h2):
    """Dexp(A)[H] = e^m [dm (c0 I + c1 B) + ds/2 (c1 I + c2 B) + c1 dB] (``_expm._dexp2``)."""
    em, c0, c1, c2, b0, q, b2 = (cache[f, 9], cache[f, 10], cache[f, 11], cache[f, 12],
                                 cache[f, 14], cache[f, 7], cache[f, 15])
    dm = 0.5 * (h0 + h2)
    ds = b0 * h0 + 2.0 * q * h1 + b2 * h2
    x = dm * c0 + 0.5 * ds * c1
    y = dm * c1 + 0.5 * ds * c2
    return (em * (x + y * b0 + c1 * (h0 - dm)), em * (y * q + c1 * h1),
            em * (x + y * b2 + c1 * (h2 - dm)))


@njit(cache=True)
def d2exp(cache, f, h0, h1, h2, k0, k1, k2):
    """D^2exp(A)[H, K] (``_expm._d2exp2`` with H1 = H, H2 = K)."""
    em, c1, c2, c3, b0, q, b2 = (cache[f, 9], cache[f, 11], cache[f, 12], cache[f, 13],
                                 cache[f, 14], cache[f, 7], cache[f, 15])
    dm1 = 0.5 * (h0 + h2)
    ds1 = b0 * h0 + 2.0 * q * h1 + b2 * h2
    dm2 = 0.5 * (k0 + k2)
    ds2 = b0 * k0 + 2.0 * q * k1 + b2 * k2
    e0, e2, f0, f2 = h0 - dm1, h2 - dm1, k0 - dm2, k2 - dm2  # dB1, dB2 diagonals
    kk = 0.5 * (dm1 * ds2 + (e0 * f0 + 2.0 * h1 * k1 + e2 * f2))
    x = kk * c1 + 0.25 * ds1 * ds2 * c2
    y = kk * c2 + 0.5 * ds1 * ds2 * c3
    u = dm1 * c1 + 0.5 * ds1 * c2
    w = 0.5 * ds2 * c2
    d0, d1, d2 = dexp(cache, f, h0, h1, h2)
    return (dm2 * d0 + em * (x + y * b0 + u * f0 + w * e0),
            dm2 * d1 + em * (y * q + u * k1 + w * h1),
            dm2 * d2 + em * (x + y * b2 + u * f2 + w * e2))


@njit(cache=True)
def dexp_inverse(cache, f):
    """The inverse of Dexp(A) on Sym(2) in the basis of ``sym_basis``: its
    columns are Dexp(A)[B_b] as coefficients (t_00, t_11, sqrt2 t_01); by the adjugate
    (Dexp(A) is near e^m I, well conditioned, where the field is used)."""
    a0, a2, a1 = dexp(cache, f, 1.0, 0.0, 0.0)
    b0, b2, b1 = dexp(cache, f, 0.0, 0.0, 1.0)
    c0, c2, c1 = dexp(cache, f, 0.0, RSQRT2, 0.0)
    a2, b2, c2 = SQRT2 * a2, SQRT2 * b2, SQRT2 * c2  # rows (t_00, t_11, sqrt2 t_01)
    # t = [[a0, b0, c0], [a1, b1, c1], [a2, b2, c2]]
    m00, m01, m02 = b1 * c2 - c1 * b2, c0 * b2 - b0 * c2, b0 * c1 - c0 * b1
    m10, m11, m12 = c1 * a2 - a1 * c2, a0 * c2 - c0 * a2, c0 * a1 - a0 * c1
    m20, m21, m22 = a1 * b2 - b1 * a2, b0 * a2 - a0 * b2, a0 * b1 - b0 * a1
    s = 1.0 / (a0 * m00 + b0 * m10 + c0 * m20)
    return (m00 * s, m01 * s, m02 * s, m10 * s, m11 * s, m12 * s, m20 * s, m21 * s, m22 * s)


@njit(cache=True)
def solve_sym(mi, p, q, r):
    """Y with Dexp(A)[Y] = (p, q, r), from ``dexp_inverse``'s matrix (row-major 9-tuple)."""
    h0, h1, h2 = p, r, SQRT2 * q
    y0 = mi[0] * h0 + mi[1] * h1 + mi[2] * h2
    y1 = mi[3] * h0 + mi[4] * h1 + mi[5] * h2
    y2 = mi[6] * h0 + mi[7] * h1 + mi[8] * h2
    return y0, RSQRT2 * y2, y1


# --- the factor's verbs (SPD's methods of the same names) ---------------------------------------
@njit(cache=True)
def basis_rows(a, row, out):
    """``tangent_basis``: E_00, E_11, (E_01 + E_10)/sqrt 2 into rows row..row+2 of out."""
    out[row, a] = 1.0
    out[row + 1, a + 3] = 1.0
    out[row + 2, a + 1] = RSQRT2
    out[row + 2, a + 2] = RSQRT2


@njit(cache=True)
def proju(a, v):
    """v <- sym(v) on the factor (``SPD.proju``)."""
    q = 0.5 * (v[a + 1] + v[a + 2])
    v[a + 1] = q
    v[a + 2] = q


@njit(cache=True)
def log_eigs(p, q, r):
    """(log l1, log l2, rad, m): the eigenvalues m +- rad of [[p, q], [q, r]], the smaller one
    as det / larger (NaN logs where not positive definite)."""
    m = 0.5 * (p + r)
    rad = math.hypot(0.5 * (p - r), q)
    big = m + rad
    small = (p * r - q * q) / big
    return (math.log(big) if big > 0 else NAN), (math.log(small) if small > 0 else NAN), rad, m


@njit(cache=True)
def logmap(a, x, y, out):
    """Log_X(Y) = G logm(G^-1 Y G^-T) G^T (``SPD.logmap``): logm of P = m I + B is
    (l1 + l2)/2 I + (l1 - l2)/(2 rad) B, the second factor atanh(t)/(t m), t = rad / m."""
    g0, g1, g2, i0, i1, i2 = chol(*sym_at(x, a))
    p, q, r = cong(i0, i1, i2, *sym_at(y, a))
    l1, l2, rad, m = log_eigs(p, q, r)
    t = rad / m
    t2 = t * t
    if t2 < ATANH_SERIES_BELOW:
        beta = (1 + t2 * (1 / 3 + t2 * (1 / 5 + t2 * (1 / 7)))) / m
    else:
        beta = 0.5 * (l1 - l2) / rad
    half = 0.5 * (l1 + l2)
    lp, lq, lr = cong(g0, g1, g2, half + beta * (p - m), beta * q, half + beta * (r - m))
    put(out, a, lp, lq, lr)


@njit(cache=True)
def dist(a, x, y):
    """sqrt(log^2 l1 + log^2 l2) of G^-1 Y G^-T (``SPD.dist``; 0 below float64's tiny)."""
    _, _, _, i0, i1, i2 = chol(*sym_at(x, a))
    l1, l2, _, _ = log_eigs(*cong(i0, i1, i2, *sym_at(y, a)))
    n2 = l1 * l1 + l2 * l2
    return math.sqrt(n2) if n2 > 2.2250738585072014e-308 else 0.0


@njit(cache=True)
def normalise(xs, s, a, atol, out):
    """out[s] <- sym(xs[s]) on the factor; False where ``SPD.check_point`` refuses it: not
    symmetric (|X - X^T| over 1 + max |X_ij| beyond atol) or not positive definite (smallest
    eigenvalue at most PD_FLOOR times the largest)."""
    x = xs[s]
    big = max(abs(x[a]), abs(x[a + 1]), abs(x[a + 2]), abs(x[a + 3]))
    if abs(x[a + 1] - x[a + 2]) / (1.0 + big) > atol:
        return False
    p, q, r = sym_at(x, a)
    m = 0.5 * (p + r)
    lmax = m + math.hypot(0.5 * (p - r), q)
    if not (lmax > 0 and (p * r - q * q) / lmax > PD_FLOOR * lmax):
        return False
    put(out[s], a, p, q, r)
    return True


@njit(cache=True)
def expmap_jvp(a, c, w, dc, dw, z, dz, cache, f):
    """z = Exp_C(W) = G e^A G^T, A = G^-1 W G^-T, and dz = G (L e^A + e^A L^T + Dexp(A)[dA])
    G^T along the frames, dA = G^-1 dW G^-T - (L A + A L^T) (``SPD.chart_map_jvp``); fills
    cache[f] for ``chart_velocity_jvp``."""
    g0, g1, g2, i0, i1, i2 = chol(*sym_at(c, a))
    p, q, r = cong(i0, i1, i2, *sym_at(w, a))
    cache[f, 0], cache[f, 1], cache[f, 2], cache[f, 3], cache[f, 4] = g0, g1, g2, i0, i1
    cache[f, 5], cache[f, 6], cache[f, 7], cache[f, 8] = i2, p, q, r
    exp_coeffs(p, q, r, cache, f)
    em, c0, c1, b0, b2 = cache[f, 9], cache[f, 10], cache[f, 11], cache[f, 14], cache[f, 15]
    e0, e1, e2 = em * (c0 + c1 * b0), em * c1 * q, em * (c0 + c1 * b2)
    put(z, a, *cong(g0, g1, g2, e0, e1, e2))
    for k in range(dc.shape[0]):
        l0, l1, l2 = frame_l(i0, i1, i2, dc, k, a)
        w0, w1, w2 = cong(i0, i1, i2, *sym_at(dw[k], a))
        la0, la1, la2 = lsym(l0, l1, l2, p, q, r)
        d0, d1, d2 = dexp(cache, f, w0 - la0, w1 - la1, w2 - la2)
        le0, le1, le2 = lsym(l0, l1, l2, e0, e1, e2)
        put(dz[k], a, *cong(g0, g1, g2, d0 + le0, d1 + le1, d2 + le2))


@njit(cache=True)
def output_tangent_jvp(a, x, v, dx, dv):
    """(v, dv) <- G sym(E) G^T at X = G G^T and G (L S + S L^T + sym(dE)) G^T along the
    frames, S = sym(E), E = v (``SPD.output_tangent_jvp``)."""
    g0, g1, g2, i0, i1, i2 = chol(*sym_at(x, a))
    p, q, r = sym_at(v, a)
    for k in range(dx.shape[0]):
        l0, l1, l2 = frame_l(i0, i1, i2, dx, k, a)
        s0, s1, s2 = lsym(l0, l1, l2, p, q, r)
        e0, e1, e2 = sym_at(dv[k], a)
        put(dv[k], a, *cong(g0, g1, g2, s0 + e0, s1 + e1, s2 + e2))
    put(v, a, *cong(g0, g1, g2, p, q, r))


@njit(cache=True)
def chart_velocity_jvp(a, w, xi, dc, dw, dxi, cache, f):
    """(xi, dxi) <- F = D Log_C(Exp_C(W))[xi] = G Y G^T, Dexp(A)[Y] = H = G^-1 xi G^-T, and
    dF = G (dY + L Y + Y L^T) G^T, dY = Dexp(A)^-1[dH - D^2exp(A)[dA, Y]],
    dH = G^-1 dxi G^-T - (L H + H L^T) (``SPD.chart_velocity_jvp``); cache[f] from
    ``expmap_jvp`` at (C, W)."""
    g0, g1, g2, i0, i1, i2, p, q, r = (cache[f, 0], cache[f, 1], cache[f, 2], cache[f, 3],
                                       cache[f, 4], cache[f, 5], cache[f, 6], cache[f, 7],
                                       cache[f, 8])
    mi = dexp_inverse(cache, f)
    h0, h1, h2 = cong(i0, i1, i2, *sym_at(xi, a))
    y0, y1, y2 = solve_sym(mi, h0, h1, h2)
    for k in range(dc.shape[0]):
        l0, l1, l2 = frame_l(i0, i1, i2, dc, k, a)
        w0, w1, w2 = cong(i0, i1, i2, *sym_at(dw[k], a))
        la0, la1, la2 = lsym(l0, l1, l2, p, q, r)
        t0, t1, t2 = d2exp(cache, f, w0 - la0, w1 - la1, w2 - la2, y0, y1, y2)
        x0, x1, x2 = cong(i0, i1, i2, *sym_at(dxi[k], a))
        lh0, lh1, lh2 = lsym(l0, l1, l2, h0, h1, h2)
        d0, d1, d2 = solve_sym(mi, x0 - lh0 - t0, x1 - lh1 - t1, x2 - lh2 - t2)
        ly0, ly1, ly2 = lsym(l0, l1, l2, y0, y1, y2)
        put(dxi[k], a, *cong(g0, g1, g2, d0 + ly0, d1 + ly1, d2 + ly2))
    put(xi, a, *cong(g0, g1, g2, y0, y1, y2))
