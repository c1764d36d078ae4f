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


def cos_sinc_q2(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """cos(r), sin(r)/r and (r cos r - sin r)/r^3 for s = r^2 >= 0 (any shape)."""
    thr = _threshold(s)
    small = s < thr
    s_big = torch.where(small, torch.full_like(s, thr), s)
    r = torch.sqrt(s_big)
    cos_b, sinc_b = torch.cos(r), torch.sin(r) / r
    q2_b = (cos_b - sinc_b) / s_big
    cos_s = _poly(s, (1.0, -1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800))
    sinc_s = _poly(s, (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800))
    q2_s = _poly(s, (-1 / 3, 1 / 30, -1 / 840, 1 / 45360, -1 / 3991680, 1 / 518918400))
    return (torch.where(small, cos_s, cos_b), torch.where(small, sinc_s, sinc_b),
            torch.where(small, q2_s, q2_b))


def dq2_ds(s: torch.Tensor, sinc: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """d q2 / d(r^2); the other two derivatives are closed: cos' = -sinc/2, sinc' = q2/2."""
    thr = _threshold(s)
    small = s < thr
    s_big = torch.where(small, torch.full_like(s, thr), s)
    big = -(sinc + 3.0 * q2) / (2.0 * s_big)
    ser = _poly(s, (1 / 30, -2 / 840, 3 / 45360, -4 / 3991680, 5 / 518918400))
    return torch.where(small, ser, big)
