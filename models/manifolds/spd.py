"""Symmetric positive definite matrices SPD(n) with the affine-invariant metric.

Ambient coordinates: the n x n matrix flattened row-major (``ambient_dim = n^2``,
``dim = n(n+1)/2``).  Tangent vectors are symmetric matrices in the same coordinates, so
``proju`` symmetrises (independently of the point).  The metric at X is
``<U, V>_X = tr(X^-1 U X^-1 V)`` (``metric``, ``norm``): the one manifold here whose metric
is *not* the Euclidean inner product of its coordinates.  Generic code that reads
coefficients with Euclidean dot products stays right because ``tangent_basis`` is orthonormal
in the Frobenius (ambient) inner product, and the RSDS field is a positive multiple of
Log_y(y*) whichever norm normalises it, so V = dist(y, y*)^2 still decreases.

Chart of the neural manifold ODE: ``phi_c = Log_c``, normal coordinates at the chart centre
(as on the sphere).  Every formula whitens by the Cholesky factor G of the base point,
C = G G^T: X -> G^-1 X G^-T is an isometry taking C to I (affine invariance), so
Exp_C(W) = G expm(G^-1 W G^-T) G^T, Log_C(Z) = G logm(G^-1 Z G^-T) G^T (the same maps as with
C^1/2, which differs from G by a rotation that commutes through expm and logm).

Repeated eigenvalues (the goal of R-LASA is 100 I, every chart starts at W = 0): nothing that
is differentiated goes through eigenvectors.  Exp and its first two derivatives are
``_expm.py``'s: closed forms for n = 2 (e^A = e^m (cosh r I + sinh(r)/r B)), the
block-triangular identity expm([[A, H], [0, A]]) = [[e^A, Dexp(A)[H]], [0, e^A]] otherwise,
smooth in A everywhere; the chart velocity D Log at Exp(A) is Dexp(A)^-1, a small solve on
Sym(n).  Log's value uses
``eigh`` (values are well conditioned); its gradient is the Daleckii-Krein formula with the
divided differences of log, which use a series when eigenvalues coincide.
"""

from __future__ import annotations

import math

import torch
from torch.autograd.function import once_differentiable

from ._expm import d2expm, dexpm, expm
from .base import Manifold, _check_keys, _spec_int, register
from .euclidean import safe_norm

# atanh(t)/t uses its series below t^2 < this (the closed form is 0/0 at t = 0; elsewhere it
# has no cancellation, so a small threshold suffices); four terms: error < t^8 / 9.
_ATANH_SERIES_BELOW = {torch.float64: 1e-4, torch.float32: 1e-2}
# A point is numerically positive definite if its smallest eigenvalue exceeds this times its
# largest (Cholesky and the whitening stay accurate); projx lifts eigenvalues to it.
_PD_FLOOR = {torch.float64: 1e-12, torch.float32: 1e-6}


def _mat(x: torch.Tensor, n: int) -> torch.Tensor:
    return x.reshape(*x.shape[:-1], n, n)


def _flat(a: torch.Tensor) -> torch.Tensor:
    return a.reshape(*a.shape[:-2], -1)


def _sym(a: torch.Tensor) -> torch.Tensor:
    return 0.5 * (a + a.transpose(-1, -2))


def _cong(g: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """g a g^T (broadcast over leading axes)."""
    return g @ a @ g.transpose(-1, -2)


def sym_basis(n: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """Frobenius-orthonormal basis of Sym(n): E_ii, then (E_ij + E_ji)/sqrt(2), i < j; (m, n, n)."""
    rows = []
    for i in range(n):
        e = torch.zeros(n, n, dtype=dtype, device=device)
        e[i, i] = 1.0
        rows.append(e)
    for i in range(n):
        for j in range(i + 1, n):
            e = torch.zeros(n, n, dtype=dtype, device=device)
            e[i, j] = e[j, i] = math.sqrt(0.5)
            rows.append(e)
    return torch.stack(rows)


def _atanhc(t: torch.Tensor) -> torch.Tensor:
    """atanh(t)/t for |t| < 1, exact 1 at t = 0 (series there, never 0/0)."""
    t2 = t * t
    small = t2 < _ATANH_SERIES_BELOW.get(t.dtype, 1e-2)
    safe = torch.where(small, torch.full_like(t, 0.5), t)
    series = 1 + t2 * (1 / 3 + t2 * (1 / 5 + t2 * (1 / 7)))
    return torch.where(small, series, torch.atanh(safe) / safe)


def log_divided_differences(lam: torch.Tensor) -> torch.Tensor:
    """(log l_i - log l_j) / (l_i - l_j), 1/l_i on the diagonal: (..., n) -> (..., n, n).

    With t = (l_i - l_j)/(l_i + l_j) in (-1, 1) it is 2 atanh(t) / (t (l_i + l_j)): smooth
    through coinciding eigenvalues."""
    li, lj = lam.unsqueeze(-1), lam.unsqueeze(-2)
    s = li + lj
    return 2.0 * _atanhc((li - lj) / s) / s


class _LogmSPD(torch.autograd.Function):
    """logm of an SPD matrix; gradient Q (L o Q^T sym(G) Q) Q^T (Daleckii-Krein)."""

    @staticmethod
    def forward(ctx, p):
        lam, q = torch.linalg.eigh(p)
        ctx.save_for_backward(lam, q)
        return (q * torch.log(lam).unsqueeze(-2)) @ q.transpose(-1, -2)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        lam, q = ctx.saved_tensors
        k = q.transpose(-1, -2) @ _sym(grad) @ q
        return q @ (k * log_divided_differences(lam)) @ q.transpose(-1, -2)


def logm_spd(p: torch.Tensor) -> torch.Tensor:
    """Matrix logarithm of SPD matrices (..., n, n), differentiable at repeated eigenvalues."""
    return _LogmSPD.apply(p)


@register("spd")
class SPD(Manifold):
    """SPD(n), affine-invariant metric; points and tangents are n x n matrices, row-major."""

    def __init__(self, n: int):
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 16:
            raise ValueError(f"SPD matrix size must be an integer in [1, 16], got {n!r}")
        self.n = n
        self.dim = n * (n + 1) // 2
        self.ambient_dim = n * n

    def spec(self) -> dict:
        return {"type": "spd", "n": self.n}

    @classmethod
    def from_spec(cls, spec: dict) -> "SPD":
        _check_keys(spec, {"type", "n"})
        return cls(_spec_int(spec, "n", 1, 16))

    def __str__(self) -> str:
        return f"SPD{self.n}"

    # --- helpers --------------------------------------------------------------------------
    def _factor(self, x: torch.Tensor):
        """(G, G^-1) with X = G G^T, G lower triangular (Cholesky).  A matrix that is not
        numerically positive definite (a rollout that ran into the boundary, a NaN) gets a NaN
        factor instead of an exception, so that the batch goes on and the NaN marks that
        point, as the other manifolds' verbs do; ``check_point`` says why at a boundary."""
        g, info = torch.linalg.cholesky_ex(_sym(_mat(x, self.n)))
        # Unconditionally: a test of info on the host would break a compiled chart step's graph.
        g = torch.where((info != 0)[..., None, None], torch.nan, g)
        eye = torch.eye(self.n, dtype=x.dtype, device=x.device).expand_as(g)
        return g, torch.linalg.solve_triangular(g, eye, upper=False)

    def _basis(self, like: torch.Tensor) -> torch.Tensor:
        return sym_basis(self.n, like.dtype, like.device)

    def _coeffs(self, h: torch.Tensor) -> torch.Tensor:
        """Coefficients of symmetric matrices (..., n, n) in ``sym_basis``: (..., m)."""
        return _flat(h) @ _flat(self._basis(h)).T

    def _from_coeffs(self, y: torch.Tensor) -> torch.Tensor:
        return _mat(y @ _flat(self._basis(y)), self.n)

    def _dexp_solve(self, a, h):
        """Y with Dexp(A)[Y] = H (Y, H symmetric): the m x m matrix of Dexp(A) on Sym(n) in
        the Frobenius-orthonormal basis, then one solve; returns (Y, that matrix)."""
        basis = self._basis(a)
        cols = dexpm(a.unsqueeze(-3), basis)  # (..., m, n, n): Dexp(A)[B_b]
        mat = self._coeffs(cols).transpose(-1, -2)  # [a, b] = <B_a, Dexp(A)[B_b]>
        y = torch.linalg.solve(mat, self._coeffs(h).unsqueeze(-1)).squeeze(-1)
        return self._from_coeffs(y), mat

    def metric(self, x, u, v):
        """<u, v>_x = tr(X^-1 U X^-1 V): (..., n^2) x3 -> (...,)."""
        _, gi = self._factor(x)
        a, b = _cong(gi, _mat(u, self.n)), _cong(gi, _mat(v, self.n))
        return (a * b).sum((-1, -2))

    def norm(self, x, u):
        """|u|_x, the affine-invariant length of a tangent vector (...,)."""
        _, gi = self._factor(x)
        return safe_norm(_flat(_cong(gi, _mat(u, self.n))))

    # --- verbs ----------------------------------------------------------------------------
    def proju(self, x, v):
        return _flat(_sym(_mat(v, self.n)))

    def projx(self, x):
        s = _sym(_mat(x, self.n))
        lam, q = torch.linalg.eigh(s)
        # Lift to twice the floor of _check_point, so that the result passes it.
        rel = _PD_FLOOR.get(x.dtype, 1e-6)
        scale = lam.abs().amax(-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny)
        lifted = (q * torch.maximum(lam, 2 * rel * scale).unsqueeze(-2)) @ q.transpose(-1, -2)
        ok = (lam[..., :1] > rel * scale).unsqueeze(-1)
        return _flat(torch.where(ok, s, _sym(lifted)))

    def expmap(self, x, u):
        return self.expmap_jvp(x, u, None, None)[0]

    def logmap(self, x, y):
        x, y = torch.broadcast_tensors(x, y)
        g, gi = self._factor(x)
        p = _sym(_cong(gi, _mat(y, self.n)))
        return _flat(_sym(_cong(g, logm_spd(p))))

    def transp(self, x, y, u):
        # Along the geodesic from X to Y: U -> E U E^T, E = (Y X^-1)^1/2 = G P^1/2 G^-1 with
        # P = G^-1 Y G^-T.
        x, y, u = torch.broadcast_tensors(x, y, u)
        g, gi = self._factor(x)
        lam, q = torch.linalg.eigh(_sym(_cong(gi, _mat(y, self.n))))
        root = (q * lam.sqrt().unsqueeze(-2)) @ q.transpose(-1, -2)
        e = g @ root @ gi
        return _flat(_sym(_cong(e, _mat(u, self.n))))

    def dist(self, x, y):
        x, y = torch.broadcast_tensors(x, y)
        _, gi = self._factor(x)
        lam = torch.linalg.eigvalsh(_sym(_cong(gi, _mat(y, self.n))))
        return safe_norm(torch.log(lam))

    def random_uniform(self, n, *, generator=None, dtype=torch.float64, center=None, radius=1.0):
        """Uniform in the geodesic ball of radius ``radius`` around ``center`` (default I) in
        normal coordinates: a direction uniform on the unit sphere of T_center (affine
        metric) and a geodesic radius radius * U^(1/dim), U uniform in [0, 1]."""
        d = torch.randn(n, self.dim, generator=generator, dtype=dtype)
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
        r = radius * torch.rand(n, 1, generator=generator, dtype=dtype) ** (1.0 / self.dim)
        w = expm(self._from_coeffs(r * d))  # Exp_I, then move to center
        if center is None:
            return _flat(_sym(w))
        g, _ = self._factor(center.to(dtype))
        return _flat(_sym(_cong(g, w)))

    def tangent_basis(self, x):
        """``sym_basis``: orthonormal in the ambient (Frobenius) inner product, in which the
        generic code reads coefficients; constant in x.  (An orthonormal basis for the
        affine metric at X is G B_k G^T.)"""
        b = _flat(self._basis(x))
        return b.expand(*x.shape[:-1], *b.shape)

    def _check_point(self, x, atol):
        a = _mat(x, self.n)
        asym = (a - a.transpose(-1, -2)).abs().amax((-1, -2))
        rel = asym / (1.0 + a.abs().amax((-1, -2)))
        if rel.numel() and rel.max().item() > atol:
            i = int(rel.reshape(-1).argmax())
            return (f"matrix {i} is not symmetric: |X - X^T| = {asym.reshape(-1)[i].item():.3g}"
                    f" (relative {rel.max().item():.3g} > {atol:g})")
        lam = torch.linalg.eigvalsh(_sym(a)).reshape(-1, self.n)
        floor = _PD_FLOOR.get(x.dtype, 1e-6) * lam[:, -1].abs()
        bad = (lam[:, 0] <= floor).nonzero()
        if len(bad):
            i = int(bad[0])
            return (f"matrix {i} is not positive definite: eigenvalues "
                    + ", ".join(f"{v:.3g}" for v in lam[i].tolist()))
        return None

    # --- differentials (exact derivatives of the formulas above) ---------------------------
    def _chart(self, c, w):
        c, w = torch.broadcast_tensors(c, w)
        g, gi = self._factor(c)
        a = _sym(_cong(gi, _mat(w, self.n)))
        return g, gi, a

    def _frame_parts(self, gi, a, dc, dw):
        """(L, dA) along the frames: L = G^-1 dG = Phi(G^-1 dC G^-T) (the Cholesky
        derivative, Phi = lower triangle with half the diagonal) and the derivative of
        A = G^-1 W G^-T, dA = G^-1 dW G^-T - L A - A L^T; None where no frame is given."""
        gi = gi.unsqueeze(-3)
        lo = None
        da = None
        if dc is not None:
            s = _cong(gi, _mat(dc, self.n))
            lo = torch.tril(s) - 0.5 * torch.diag_embed(torch.diagonal(s, dim1=-2, dim2=-1))
            la = lo @ a.unsqueeze(-3)
            da = -(la + la.transpose(-1, -2))
        if dw is not None:
            dwa = _sym(_cong(gi, _mat(dw, self.n)))
            da = dwa if da is None else da + dwa
        return lo, da

    def output_tangent_jvp(self, x, e, dx, de):
        """xi = G sym(E) G^T (X = G G^T, Cholesky) and its derivative along the frames.

        sym(E)'s coordinates in ``sym_basis`` are xi's coefficients in the frame G B_k G^T,
        orthonormal for the affine-invariant metric at X: |xi|_X = |sym(E)|_F whatever X's
        eigenvalues, so the flow's Riemannian speed is bounded by the network's output (read
        as matrix entries, proju's reading, it grows like 1 / lambda_min(X): training diverged
        into SPD's boundary).  dxi = G (L S + S L^T + sym(dE)) G^T with L = G^-1 dG.  The fast
        path computes this same xi (models/fast/_spd_kernels.py, n = 2)."""
        x, e = torch.broadcast_tensors(x, e)
        g, gi = self._factor(x)
        s = _sym(_mat(e, self.n))
        out = _flat(_sym(_cong(g, s)))
        if dx is None and de is None:
            return out, None
        inner = 0.0
        if dx is not None:
            _, minus_ls = self._frame_parts(gi, s, dx, None)  # -(L S + S L^T)
            inner = -minus_ls
        if de is not None:
            inner = inner + _sym(_mat(de, self.n))
        return out, _flat(_sym(_cong(g.unsqueeze(-3), inner)))

    def expmap_jvp(self, x, u, dx, du):
        return self.chart_map_jvp(x, u, dx, du)[:2]

    def chart_map_jvp(self, c, w, dc, dw):
        g, gi, a = self._chart(c, w)
        e = _sym(expm(a))
        z = _flat(_sym(_cong(g, e)))
        if dc is None and dw is None:
            return z, None, (g, gi, a)
        lo, da = self._frame_parts(gi, a, dc, dw)
        inner = dexpm(a.unsqueeze(-3), da)  # Z = G e^A G^T: dZ = G (L e^A + e^A L^T + dE) G^T
        if lo is not None:
            le = lo @ e.unsqueeze(-3)
            inner = inner + le + le.transpose(-1, -2)
        return z, _flat(_sym(_cong(g.unsqueeze(-3), inner))), (g, gi, a)

    def chart_velocity_jvp(self, c, w, xi, dc, dw, dxi, cache=None):
        # F = D Log_C(Z)[Xi] at Z = Exp_C(W) = G Y G^T with Dexp(A)[Y] = H = G^-1 Xi G^-T.
        g, gi, a = self._chart(c, w) if cache is None else cache
        h = _sym(_cong(gi, _mat(xi, self.n)))
        y, mat = self._dexp_solve(a, h)
        out = _flat(_sym(_cong(g, y)))
        if dc is None and dw is None and dxi is None:
            return out, None
        # dY = Dexp(A)^-1 [dH - D^2exp(A)[dA, Y]],  dH = G^-1 dXi G^-T - L H - H L^T,
        # dF = G (dY + L Y + Y L^T) G^T.
        lo, da = self._frame_parts(gi, a, dc, dw)
        k = next(f for f in (dc, dw, dxi) if f is not None).shape[-2]
        rhs = torch.zeros(*h.shape[:-2], k, self.n, self.n, dtype=h.dtype, device=h.device)
        if dxi is not None:
            rhs = rhs + _sym(_cong(gi.unsqueeze(-3), _mat(dxi, self.n)))
        if lo is not None:
            lh = lo @ h.unsqueeze(-3)
            rhs = rhs - lh - lh.transpose(-1, -2)
        if da is not None:
            rhs = rhs - d2expm(a.unsqueeze(-3), _sym(da), y.unsqueeze(-3))
        dy = torch.linalg.solve(mat.unsqueeze(-3), self._coeffs(rhs).unsqueeze(-1))
        inner = self._from_coeffs(dy.squeeze(-1))
        if lo is not None:
            ly = lo @ y.unsqueeze(-3)
            inner = inner + ly + ly.transpose(-1, -2)
        return out, _flat(_sym(_cong(g.unsqueeze(-3), inner)))
