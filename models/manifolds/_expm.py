"""The exponential of symmetric matrices and its first two derivatives, for SPD(n).

``expm``, ``dexpm`` (Dexp(A)[H]) and ``d2expm`` (D^2exp(A)[H1, H2]) take symmetric (..., n, n)
matrices and broadcast.  For n = 2 they are closed forms; otherwise ``torch.linalg.matrix_exp``
of block-triangular matrices (expm([[A, H], [0, A]]) = [[e^A, Dexp(A)[H]], [0, e^A]], and the
3 x 3 block form for the second derivative), smooth in A everywhere.

Why n = 2 has its own formulas: the R-LASA skills live on SPD(2), and ``matrix_exp`` (with its
backward, another ``matrix_exp`` of twice the size) of tiny blocks was ~55% of an SPD field's
time.  A 2 x 2 symmetric A = m I + B with m = tr(A)/2 and B traceless, B^2 = s I,
s = r^2 = tr(B^2)/2 >= 0, so

    e^A = e^m (c0 I + c1 B),   c0 = cosh r,  c1 = sinh(r)/r,

and with c2 = (c0 - c1)/s = 2 dc1/ds and c3 = dc2/ds (dc0/ds = c1/2), differentiating along
H (dm = tr(H)/2, dB = H - dm I, ds = tr(B dB)):

    Dexp(A)[H] = e^m [dm (c0 I + c1 B) + ds/2 (c1 I + c2 B) + c1 dB].

No eigenvectors, so nothing breaks at repeated eigenvalues (B = 0, every chart's start).  The
c_k are even in r; near s = 0 they cancel (c2, c3) or divide 0 by 0, so a series in s is used
below a per-dtype threshold, the sphere's treatment (``_series.py``) with cosh for cos.
"""

from __future__ import annotations

import torch

from ._series import _poly, _select

# Below this s = r^2 the series are used; six terms keep the truncation error below float64
# resolution there, and the closed forms' cancellation (~eps/s, ~eps/s^2 for c3) is small above.
_SERIES_BELOW = {torch.float64: 1e-2, torch.float32: 1e-1}


def _closed(s):
    r = torch.sqrt(s)
    c0, c1 = torch.cosh(r), torch.sinh(r) / r
    c2 = (c0 - c1) / s
    return c0, c1, c2, (c1 - 3.0 * c2) / (2.0 * s)


def _series(s):
    return (_poly(s, (1.0, 1 / 2, 1 / 24, 1 / 720, 1 / 40320, 1 / 3628800)),
            _poly(s, (1.0, 1 / 6, 1 / 120, 1 / 5040, 1 / 362880, 1 / 39916800)),
            _poly(s, (1 / 3, 1 / 30, 1 / 840, 1 / 45360, 1 / 3991680, 1 / 518918400)),
            _poly(s, (1 / 30, 2 / 840, 3 / 45360, 4 / 3991680, 5 / 518918400)))


def _parts(a):
    """(e^m, B, s, (c0, c1, c2, c3)) of a 2 x 2 symmetric A; scalars shaped (..., 1, 1)."""
    m = 0.5 * (a[..., :1, :1] + a[..., 1:, 1:])
    eye = torch.eye(2, dtype=a.dtype, device=a.device)
    b = a - m * eye
    s = (b[..., :1, :1] ** 2 + b[..., :1, 1:] * b[..., 1:, :1]).clamp_min(0.0)
    return torch.exp(m), b, s, _select(s, _SERIES_BELOW.get(a.dtype, 1e-1), _series, _closed)


def _along(h, b):
    """(dm, dB, ds) of a direction H at B: tr(H)/2, H - dm I, tr(B dB) = tr(B H)."""
    dm = 0.5 * (h[..., :1, :1] + h[..., 1:, 1:])
    eye = torch.eye(2, dtype=h.dtype, device=h.device)
    ds = (b * h.transpose(-1, -2)).sum((-1, -2), keepdim=True)
    return dm, h - dm * eye, ds


def _i_plus(x, y, b):
    """x I + y B for scalars (..., 1, 1)."""
    return x * torch.eye(2, dtype=b.dtype, device=b.device) + y * b


def _dexp2(em, b, c, h):
    c0, c1, c2, _ = c
    dm, db, ds = _along(h, b)
    return em * (_i_plus(dm * c0 + 0.5 * ds * c1, dm * c1 + 0.5 * ds * c2, b) + c1 * db)


def expm(a: torch.Tensor) -> torch.Tensor:
    """e^A for symmetric A (..., n, n)."""
    if a.shape[-1] != 2:
        return torch.linalg.matrix_exp(a)
    em, b, _, (c0, c1, _, _) = _parts(a)
    return em * _i_plus(c0, c1, b)


def dexpm(a: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Dexp(A)[H]; a broadcasts against h (..., n, n)."""
    if h.shape[-1] == 2:
        em, b, _, c = _parts(a)
        return _dexp2(em, b, c, h)
    return dexpm_block(a, h)


def dexpm_block(a: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """``dexpm`` by the block identity, for any n (the reference of the closed form)."""
    n = h.shape[-1]
    a, h = torch.broadcast_tensors(a, h)
    top = torch.cat([a, h], -1)
    bottom = torch.cat([torch.zeros_like(a), a], -1)
    return torch.linalg.matrix_exp(torch.cat([top, bottom], -2))[..., :n, n:]


def _d2exp2(a, h1, h2):
    # The derivative of Dexp(A)[H1] along H2 (dm2 from e^m, ds2 from the c_k, dB2 from B):
    # symmetric in H1, H2 term by term.
    em, b, _, c = _parts(a)
    _, c1, c2, c3 = c
    dm1, db1, ds1 = _along(h1, b)
    dm2, db2, ds2 = _along(h2, b)
    dds = (db1 * db2.transpose(-1, -2)).sum((-1, -2), keepdim=True)  # tr(dB1 dB2)
    inner = (_i_plus(0.5 * (dm1 * ds2 + dds) * c1 + 0.25 * ds1 * ds2 * c2,
                     0.5 * (dm1 * ds2 + dds) * c2 + 0.5 * ds1 * ds2 * c3, b)
             + (dm1 * c1 + 0.5 * ds1 * c2) * db2 + 0.5 * ds2 * c2 * db1)
    return dm2 * _dexp2(em, b, c, h1) + em * inner


def d2expm(a: torch.Tensor, h1: torch.Tensor, h2: torch.Tensor) -> torch.Tensor:
    """D^2 exp(A)[H1, H2] for symmetric A, H1, H2 (broadcast).  General n: T + T^T with T
    the (1, 3) block of expm([[A, H1, 0], [0, A, H2], [0, 0, A]]) (T^T is the block with H1,
    H2 swapped)."""
    if h1.shape[-1] == 2:
        return _d2exp2(a, h1, h2)
    return d2expm_block(a, h1, h2)


def d2expm_block(a: torch.Tensor, h1: torch.Tensor, h2: torch.Tensor) -> torch.Tensor:
    """``d2expm`` by the 3 x 3 block identity, for any n (the reference of the closed form)."""
    n = h1.shape[-1]
    a, h1, h2 = torch.broadcast_tensors(a, h1, h2)
    z = torch.zeros_like(a)
    big = torch.cat([torch.cat([a, h1, z], -1), torch.cat([z, a, h2], -1),
                     torch.cat([z, z, a], -1)], -2)
    t = torch.linalg.matrix_exp(big)[..., :n, 2 * n:]
    return t + t.transpose(-1, -2)
