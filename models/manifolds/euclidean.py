"""Euclidean space R^n: charts are translations, every differential is the identity."""

from __future__ import annotations

import torch

from .base import Manifold, _check_keys, _spec_int, register, sum_last


def safe_norm(v: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
    """|v| over the last axis with a zero (not NaN) gradient at v = 0."""
    n2 = sum_last(v * v, keepdim)
    pos = n2 > torch.finfo(v.dtype).tiny
    return torch.where(pos, torch.sqrt(torch.where(pos, n2, torch.ones_like(n2))),
                       torch.zeros_like(n2))


@register("euclidean")
class Euclidean(Manifold):
    """R^n with the standard metric; ``dim == ambient_dim == n``."""

    def __init__(self, dim: int):
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"Euclidean dimension must be a positive integer, got {dim!r}")
        self.dim = self.ambient_dim = dim

    def spec(self) -> dict:
        return {"type": "euclidean", "dim": self.dim}

    @classmethod
    def from_spec(cls, spec: dict) -> "Euclidean":
        _check_keys(spec, {"type", "dim"})
        return cls(_spec_int(spec, "dim", 1))

    def __str__(self) -> str:
        return f"R{self.dim}"

    def expmap(self, x, u):
        return x + u

    def logmap(self, x, y):
        return y - x

    def proju(self, x, v):
        return v

    def projx(self, x):
        return x

    def transp(self, x, y, u):
        return u

    def dist(self, x, y):
        return safe_norm(y - x)

    def random_uniform(self, n, *, generator=None, dtype=torch.float64, center=None, radius=1.0):
        u = torch.rand(n, self.dim, generator=generator, dtype=dtype) * 2.0 - 1.0
        c = torch.zeros(self.dim, dtype=dtype) if center is None else center.to(dtype)
        return c + radius * u

    def tangent_basis(self, x):
        eye = torch.eye(self.dim, dtype=x.dtype, device=x.device)
        return eye.expand(*x.shape[:-1], self.dim, self.dim)

    def expmap_jvp(self, x, u, dx, du):
        frames = [f for f in (dx, du) if f is not None]
        return x + u, (sum(frames) if frames else None)

    def chart_velocity_jvp(self, c, w, xi, dc, dw, dxi, cache=None):
        return xi, dxi
