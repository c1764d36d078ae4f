"""The unit sphere S^d in R^(d+1) (paper Table 1), with the differentials the chart method needs.

Quaternions are points of S^3 in whatever coordinate order the caller uses (the robot uses
(x, y, z, w)); nothing here depends on the order.
"""

from __future__ import annotations

import math

import torch

from ._series import cos_sinc_q2, dq2_ds
from .base import Manifold, _check_keys, _spec_int, inner, register, sum_last

# Log's ratio theta / sin(theta) uses its series in s^2 = sin^2(theta) below this.
_LOG_SERIES_BELOW = {torch.float64: 1e-4, torch.float32: 1e-2}


def _frame_dot(frame: torch.Tensor | None, v: torch.Tensor) -> torch.Tensor | float:
    """<frame_k, v> for a frame (..., k, n) and a vector (..., n) -> (..., k); 0 for None."""
    return 0.0 if frame is None else sum_last(frame * v.unsqueeze(-2))


def _col(a):
    """(..., k) scalars -> (..., k, 1) to scale frame rows; floats pass through."""
    return a.unsqueeze(-1) if isinstance(a, torch.Tensor) else a


@register("sphere")
class Sphere(Manifold):
    """S^d = {x in R^(d+1) : |x| = 1}; ``dim = d``, ``ambient_dim = d + 1``."""

    def __init__(self, dim: int):
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"sphere dimension must be a positive integer, got {dim!r}")
        self.dim = dim
        self.ambient_dim = dim + 1

    def spec(self) -> dict:
        return {"type": "sphere", "dim": self.dim}

    @classmethod
    def from_spec(cls, spec: dict) -> "Sphere":
        _check_keys(spec, {"type", "dim"})
        return cls(_spec_int(spec, "dim", 1))

    def __str__(self) -> str:
        return f"S{self.dim}"

    # --- verbs ----------------------------------------------------------------------------
    def proju(self, x, v):
        return v - inner(x, v, keepdim=True) * x

    def projx(self, x):
        return x / x.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny)

    def expmap(self, x, u):
        cos, sinc, _ = cos_sinc_q2(inner(u, u, keepdim=True))
        return cos * x + sinc * u

    def logmap(self, x, y):
        c = inner(x, y, keepdim=True)
        u = y - c * x  # component of y orthogonal to x; |u| = sin(theta)
        s2 = inner(u, u, keepdim=True)
        tiny = torch.finfo(x.dtype).tiny
        thr = _LOG_SERIES_BELOW.get(x.dtype, 1e-2)
        s = torch.sqrt(s2.clamp_min(tiny))
        ratio_big = torch.atan2(s, c) / s
        # asin(s)/s, valid on the near side (c > 0) of a tiny s.
        ratio_small = 1 + s2 * (1 / 6 + s2 * (3 / 40 + s2 * (5 / 112 + s2 * 35 / 1152)))
        near = (s2 < thr) & (c > 0)
        out = torch.where(near, ratio_small, ratio_big) * u
        # On the cut locus (y = -x) every direction is a minimising geodesic: pick one,
        # of length pi, so that Log stays finite and |Log| = dist still holds.
        antipodal = (c < 0) & (s2 < math.sqrt(tiny))
        fallback = math.pi * self.tangent_basis(x)[..., 0, :]
        return torch.where(antipodal, fallback, out)

    def transp(self, x, y, u):
        denom = (1.0 + inner(x, y, keepdim=True)).clamp_min(torch.finfo(x.dtype).eps)
        return u - inner(y, u, keepdim=True) / denom * (x + y)

    def dist(self, x, y):
        c = inner(x, y)
        u = y - c.unsqueeze(-1) * x
        s = torch.sqrt(inner(u, u).clamp_min(torch.finfo(x.dtype).tiny))
        return torch.atan2(s, c)

    def random_uniform(self, n, *, generator=None, dtype=torch.float64, center=None, radius=1.0):
        x = torch.randn(n, self.ambient_dim, generator=generator, dtype=dtype)
        return self.projx(x)

    def tangent_basis(self, x):
        # Householder reflection H with H e_n = -sign(x_n) x: its other rows span T_x.
        n = self.ambient_dim
        sign = torch.where(x[..., -1:] >= 0, 1.0, -1.0).to(x.dtype)
        e_n = torch.zeros_like(x)
        e_n[..., -1] = 1.0
        v = x + sign * e_n
        vv = inner(v, v, keepdim=True).unsqueeze(-1)
        eye = torch.eye(n, dtype=x.dtype, device=x.device)
        h = eye - 2.0 * v.unsqueeze(-1) * v.unsqueeze(-2) / vv
        return h[..., : n - 1, :]

    def _check_point(self, x, atol):
        err = (x.norm(dim=-1) - 1.0).abs()
        worst = err.max().item() if err.numel() else 0.0
        if worst > atol:
            return f"|x| differs from 1 by {worst:.3g} (> {atol:g})"
        return None

    # --- differentials (exact derivatives of the ambient formulas) ------------------------
    def proju_jvp(self, x, v, dx, dv):
        xv = inner(x, v, keepdim=True)
        out = v - xv * x
        if dx is None and dv is None:
            return out, None
        dxv = _frame_dot(dx, v) + _frame_dot(dv, x)
        d = -_col(dxv) * x.unsqueeze(-2)
        if dv is not None:
            d = d + dv
        if dx is not None:
            d = d - xv.unsqueeze(-2) * dx
        return out, d

    def expmap_jvp(self, x, u, dx, du):
        s = inner(u, u, keepdim=True)
        return self._expmap_jvp(x, u, dx, du, s, cos_sinc_q2(s))

    def _expmap_jvp(self, x, u, dx, du, s, series):
        cos, sinc, q2 = series
        z = cos * x + sinc * u
        if dx is None and du is None:
            return z, None
        parts = []
        if dx is not None:
            parts.append(cos.unsqueeze(-2) * dx)
        if du is not None:
            ds = 2.0 * _frame_dot(du, u)  # d(r^2), (..., k)
            radial = -0.5 * sinc * x + 0.5 * q2 * u  # d z / d(r^2) at fixed x, u-direction
            parts.append(sinc.unsqueeze(-2) * du + _col(ds) * radial.unsqueeze(-2))
        return z, sum(parts)

    def chart_map_jvp(self, c, w, dc, dw):
        s = inner(w, w, keepdim=True)
        series = cos_sinc_q2(s)
        z, dz = self._expmap_jvp(c, w, dc, dw, s, series)
        return z, dz, (s, series)

    def chart_velocity_jvp(self, c, w, xi, dc, dw, dxi, cache=None):
        # F = D Log_c(Exp_c(w))[xi] = (r / sin r) xi + a (q w + c), with
        #   a = cos r <xi, w> - r sin r <xi, c>,  q = (1 - r cot r) / r^2,
        # derived by inverting D Exp_c(w) on the radial / perpendicular split of T_z.
        if cache is None:
            s = inner(w, w, keepdim=True)
            cos, sinc, q2 = cos_sinc_q2(s)
        else:
            s, (cos, sinc, q2) = cache
        p = 1.0 / sinc
        m = s * sinc
        q = -q2 / sinc
        xw, xc = inner(xi, w, keepdim=True), inner(xi, c, keepdim=True)
        a = cos * xw - m * xc
        qwc = q * w + c
        out = p * xi + a * qwc
        if dc is None and dw is None and dxi is None:
            return out, None
        dq2 = dq2_ds(s, sinc, q2)
        dcos = -0.5 * sinc
        dsinc = 0.5 * q2
        dp = -dsinc / sinc**2
        dm = sinc + s * dsinc
        dq = -dq2 / sinc + q2 * dsinc / sinc**2
        if dc is not None and dw is not None and dxi is not None:
            # The flow's path, with every frame: the same formula with the frame dot
            # products and the two rank-one terms as batched matmuls (fewer, larger ops).
            g1 = dw @ torch.stack([w, xi], -1)  # (..., k, 2): <dw, w>, <dw, xi>
            g2 = dxi @ torch.stack([w, c], -1)  # <dxi, w>, <dxi, c>
            g3 = dc @ xi.unsqueeze(-1)  # <dc, xi>
            ds = 2.0 * g1[..., :1]
            da = ds * (dcos * xw - dm * xc).unsqueeze(-2) \
                + cos.unsqueeze(-2) * (g2[..., :1] + g1[..., 1:]) \
                - m.unsqueeze(-2) * (g2[..., 1:] + g3)
            rank_one = torch.stack([dp * xi + a * dq * w, qwc], -2)  # (..., 2, n)
            d = torch.cat([ds, da], -1) @ rank_one
            return out, d + p.unsqueeze(-2) * dxi + (a * q).unsqueeze(-2) * dw \
                + a.unsqueeze(-2) * dc
        ds = 2.0 * _frame_dot(dw, w)
        dxw = _frame_dot(dxi, w) + _frame_dot(dw, xi)
        dxc = _frame_dot(dxi, c) + _frame_dot(dc, xi)
        da = _col(ds) * (dcos * xw - dm * xc).unsqueeze(-2) \
            + cos.unsqueeze(-2) * _col(dxw) - m.unsqueeze(-2) * _col(dxc)
        d = da * qwc.unsqueeze(-2) + _col(ds) * (dp * xi + a * dq * w).unsqueeze(-2)
        if dxi is not None:
            d = d + p.unsqueeze(-2) * dxi
        if dw is not None:
            d = d + (a * q).unsqueeze(-2) * dw
        if dc is not None:
            d = d + a.unsqueeze(-2) * dc
        return out, d
