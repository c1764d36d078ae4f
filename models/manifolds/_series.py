"""Even scalar functions of r^2 that the sphere formulas need, safe at r = 0.

Every sphere formula (Exp, its differential, the chart velocity D Log o Exp) is built
from three functions of s = r^2 and their derivatives d/ds:

    cos(r),   sinc(r) = sin(r)/r,   q2(r) = (r cos r - sin r) / r^3

Near r = 0 the closed forms cancel catastrophically (or divide 0 by 0), so a Taylor series
in s is used below a per-dtype threshold.  ``torch.where`` selects the branch and the
closed-form branch is fed a clamped ``s`` so that neither branch produces NaN/inf: NaN in an
unselected branch would still poison reverse-mode gradients (0 * nan = nan).
"""

from __future__ import annotations

import torch

# Series are used for s = r^2 below this threshold.  Five terms keep the truncation error
# far below float64 resolution there; the closed form's cancellation error is ~eps/s above.
_SERIES_BELOW = {torch.float64: 1e-2, torch.float32: 1e-1}


def _threshold(s: torch.Tensor) -> float:
    return _SERIES_BELOW.get(s.dtype, 1e-1)


def _poly(s: torch.Tensor, coeffs: tuple[float, ...]) -> torch.Tensor:
    out = torch.full_like(s, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        out = out * s + c
    return out


def _select(s, thr, series_fn, closed_fn):
    """Evaluate only the branch(es) some element needs (most batches need one).  Inside a
    ``torch.compile``d graph (``flow.compiled_steps``) both, and ``torch.where`` keeps one:
    counting the small elements would break the graph, and the values are the same."""
    small = s < thr
    if torch.compiler.is_compiling():
        return _where_select(small, s, thr, series_fn, closed_fn)
    n_small = int(small.sum())
    if n_small == 0:
        return closed_fn(s)
    if n_small == small.numel():
        return series_fn(s)
    return _where_select(small, s, thr, series_fn, closed_fn)


def _where_select(small, s, thr, series_fn, closed_fn):
    s_big = torch.where(small, torch.full_like(s, thr), s)
    pairs = zip(series_fn(s), closed_fn(s_big), strict=True)
    return tuple(torch.where(small, a, b) for a, b in pairs)


def _closed(s):
    r = torch.sqrt(s)
    cos, sinc = torch.cos(r), torch.sin(r) / r
    return cos, sinc, (cos - sinc) / s


def _series(s):
    return (_poly(s, (1.0, -1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800)),
            _poly(s, (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800)),
            _poly(s, (-1 / 3, 1 / 30, -1 / 840, 1 / 45360, -1 / 3991680, 1 / 518918400)))


def cos_sinc_q2(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """cos(r), sin(r)/r and (r cos r - sin r)/r^3 for s = r^2 >= 0 (any shape)."""
    return _select(s, _threshold(s), _series, _closed)


def dq2_ds(s: torch.Tensor, sinc: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """d q2 / d(r^2); the other two derivatives are closed: cos' = -sinc/2, sinc' = q2/2."""
    def series(s):
        return (_poly(s, (1 / 30, -2 / 840, 3 / 45360, -4 / 3991680, 5 / 518918400)),)

    def closed(s):  # sinc and q2 are given: only s is clamped where the series is taken
        return (-(sinc + 3.0 * q2) / (2.0 * s),)

    return _select(s, _threshold(s), series, closed)[0]
