"""Cartesian products (R^3 x S^3 for a pose): every verb splits the coordinates per factor.

The metric is the sum of the factors' metrics, so the distance is sqrt(sum of d_i^2) and, with
ambient coordinates, inner products stay Euclidean.
"""

from __future__ import annotations

import torch

from .base import Manifold, _check_keys, manifold_from_spec, register
from .euclidean import Euclidean, safe_norm
from .sphere import Sphere


def _split(t: torch.Tensor | None, sizes: list[int]):
    return [None] * len(sizes) if t is None else list(torch.split(t, sizes, dim=-1))


def _cat(parts):
    return None if parts[0] is None else torch.cat(parts, dim=-1)


@register("product")
class Product(Manifold):
    """M_1 x ... x M_m; points concatenate the factors' coordinates in order."""

    def __init__(self, *factors: Manifold):
        if len(factors) == 1 and isinstance(factors[0], (list, tuple)):
            factors = tuple(factors[0])
        if not factors or not all(isinstance(f, Manifold) for f in factors):
            raise ValueError("Product needs at least one Manifold factor")
        self._factors = list(factors)
        self.sizes = [f.ambient_dim for f in self._factors]
        self.ambient_dim = sum(self.sizes)
        self.dim = sum(f.dim for f in self._factors)

    def factors(self) -> list[Manifold]:
        return list(self._factors)

    def spec(self) -> dict:
        return {"type": "product", "factors": [f.spec() for f in self._factors]}

    @classmethod
    def from_spec(cls, spec: dict) -> "Product":
        _check_keys(spec, {"type", "factors"})
        factors = spec.get("factors")
        if not isinstance(factors, list) or not 1 <= len(factors) <= 16:
            raise ValueError("manifold spec 'product': 'factors' must be a list of 1 to 16 specs")
        return cls(*[manifold_from_spec(f) for f in factors])

    def __str__(self) -> str:
        return "x".join(str(f) for f in self._factors)

    def _map(self, name, *tensors):
        parts = zip(*[_split(t, self.sizes) for t in tensors], strict=True)
        return [getattr(f, name)(*p) for f, p in zip(self._factors, parts, strict=True)]

    def expmap(self, x, u):
        return torch.cat(self._map("expmap", x, u), dim=-1)

    def logmap(self, x, y):
        return torch.cat(self._map("logmap", x, y), dim=-1)

    def proju(self, x, v):
        return torch.cat(self._map("proju", x, v), dim=-1)

    def projx(self, x):
        return torch.cat(self._map("projx", x), dim=-1)

    def transp(self, x, y, u):
        return torch.cat(self._map("transp", x, y, u), dim=-1)

    def dist(self, x, y):
        d = torch.stack(self._map("dist", x, y), dim=-1)
        return safe_norm(d)

    def random_uniform(self, n, *, generator=None, dtype=torch.float64, center=None, radius=1.0):
        centers = _split(center, self.sizes)
        return torch.cat([f.random_uniform(n, generator=generator, dtype=dtype, center=c,
                                           radius=radius)
                          for f, c in zip(self._factors, centers, strict=True)], dim=-1)

    def tangent_basis(self, x):
        out = x.new_zeros(*x.shape[:-1], self.dim, self.ambient_dim)
        row = col = 0
        for f, xf in zip(self._factors, _split(x, self.sizes), strict=True):
            out[..., row:row + f.dim, col:col + f.ambient_dim] = f.tangent_basis(xf)
            row, col = row + f.dim, col + f.ambient_dim
        return out

    def _check_point(self, x, atol):
        for f, xf in zip(self._factors, _split(x, self.sizes), strict=True):
            reason = f._check_point(xf, atol)
            if reason is not None:
                return f"factor {f}: {reason}"
        return None

    def _map_jvp(self, name, *tensors):
        parts = zip(*[_split(t, self.sizes) for t in tensors], strict=True)
        outs = [getattr(f, name)(*p) for f, p in zip(self._factors, parts, strict=True)]
        return _cat([o[0] for o in outs]), _cat([o[1] for o in outs])

    def proju_jvp(self, x, v, dx, dv):
        return self._map_jvp("proju_jvp", x, v, dx, dv)

    def output_tangent_jvp(self, x, e, dx, de):
        return self._map_jvp("output_tangent_jvp", x, e, dx, de)

    def expmap_jvp(self, x, u, dx, du):
        return self._map_jvp("expmap_jvp", x, u, dx, du)

    def chart_map_jvp(self, c, w, dc, dw):
        parts = zip(*[_split(t, self.sizes) for t in (c, w, dc, dw)], strict=True)
        outs = [f.chart_map_jvp(*p) for f, p in zip(self._factors, parts, strict=True)]
        return _cat([o[0] for o in outs]), _cat([o[1] for o in outs]), [o[2] for o in outs]

    def chart_velocity_jvp(self, c, w, xi, dc, dw, dxi, cache=None):
        parts = zip(*[_split(t, self.sizes) for t in (c, w, xi, dc, dw, dxi)], strict=True)
        caches = cache if cache is not None else [None] * len(self._factors)
        outs = [f.chart_velocity_jvp(*p, cache=k)
                for f, p, k in zip(self._factors, parts, caches, strict=True)]
        return _cat([o[0] for o in outs]), _cat([o[1] for o in outs])


def pose_manifold() -> Product:
    """R^3 x S^3, a tool pose: a position in metres and a unit quaternion (x, y, z, w)."""
    return Product(Euclidean(3), Sphere(3))
