"""The manifold interface and the registry that turns a JSON spec into a manifold.

Conventions (geoopt's): points ``x, y`` and tangent vectors ``u, v`` are torch tensors whose
last axis holds the ambient coordinates (``ambient_dim`` of them); every verb broadcasts over
the leading axes.  Tangent vectors are stored in ambient coordinates too, so the Riemannian
metric of every manifold here is the Euclidean inner product of the embedding.

Differentials used by the flow (``expmap_jvp``, ``chart_velocity_jvp``) take *tangent frames*:
tensors of shape ``(..., k, ambient_dim)`` holding k directional derivatives of the matching
point or vector of shape ``(..., ambient_dim)``.  They are the exact derivatives of the
ambient formulas, which is what makes the pullback the exact inverse differential of the
discrete map ``psi`` (docs/models.md section 3).

Adding a manifold (SPD, say) is one module: subclass ``Manifold``, implement the abstract
verbs, decorate with ``@register("name")``, add one case to ``tests/models/test_manifolds.py``.
"""

from __future__ import annotations

import abc
from typing import Any, Callable

import torch

# The one tolerance for points that come from outside (demonstrations, served states, a model's
# attractor): how far a sphere factor's norm may be from 1 (and, relative, how large a
# velocity's normal component may be) before the value is refused instead of projected.
# Such data are often float32, recorded, or from a sensor or integrator that renormalises only
# now and then, so they are slightly off, and projecting them is harmless (a quaternion's
# normalisation does not change its rotation).  A deviation beyond 1e-3 is a wrong input
# (wrong coordinate order, an unnormalised quaternion), not rounding.  The skill server used
# 1e-4 and the trainer 1e-3: the looser value keeps every state a trainer accepted servable.
ON_MANIFOLD_ATOL = 1e-3

_REGISTRY: dict[str, Callable[[dict], "Manifold"]] = {}


def register(name: str):
    """Class decorator: make ``manifold_from_spec({"type": name, ...})`` build this class."""

    def deco(cls):
        _REGISTRY[name] = cls.from_spec
        cls.type_name = name
        return cls

    return deco


def manifold_from_spec(spec: Any) -> "Manifold":
    """Build a manifold from its ``spec()`` dict; ValueError with the reason on a bad spec."""
    if not isinstance(spec, dict):
        raise ValueError(f"manifold spec must be a dict, got {type(spec).__name__}")
    kind = spec.get("type")
    if not isinstance(kind, str) or kind not in _REGISTRY:  # a list would raise TypeError
        raise ValueError(f"unknown manifold type {kind!r}; valid types: {sorted(_REGISTRY)}")
    return _REGISTRY[kind](spec)


def _spec_int(spec: dict, key: str, low: int, high: int = 1 << 16) -> int:
    value = spec.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"manifold spec {spec.get('type')!r}: {key!r} must be an integer in "
                         f"[{low}, {high}], got {value!r}")
    return value


def _check_keys(spec: dict, allowed: set[str]) -> None:
    extra = set(spec) - allowed
    if extra:
        raise ValueError(f"manifold spec {spec.get('type')!r}: unknown keys {sorted(extra)}")


_ONES: dict = {}


def sum_last(t: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
    """Sum over a short last axis.  A matrix-vector product with ones: about 3x faster on CPU
    than ``sum(-1)`` for the 2-7 coordinates used here, which matters inside 32 ODE steps."""
    key = (t.shape[-1], t.dtype, t.device)
    ones = _ONES.get(key)
    if ones is None:
        ones = _ONES[key] = torch.ones(t.shape[-1], dtype=t.dtype, device=t.device)
    out = t @ ones
    return out.unsqueeze(-1) if keepdim else out


def inner(u: torch.Tensor, v: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
    """Euclidean inner product over the last axis (the metric of every manifold here)."""
    return sum_last(u * v, keepdim)


class Manifold(abc.ABC):
    """A Riemannian manifold embedded in R^ambient_dim (see the module docstring)."""

    type_name = "abstract"
    dim: int  # intrinsic dimension
    ambient_dim: int  # number of coordinates of a point

    # --- identity -------------------------------------------------------------------------
    @abc.abstractmethod
    def spec(self) -> dict: ...

    @classmethod
    @abc.abstractmethod
    def from_spec(cls, spec: dict) -> "Manifold": ...

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Manifold) and self.spec() == other.spec()

    def __hash__(self) -> int:
        return hash(str(self.spec()))

    def __repr__(self) -> str:
        return f"<manifold {self}>"

    # --- verbs (math order) ---------------------------------------------------------------
    @abc.abstractmethod
    def expmap(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Exp_x(u): (..., n), (..., n) -> (..., n)."""

    @abc.abstractmethod
    def logmap(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Log_x(y) in T_x: (..., n), (..., n) -> (..., n); finite on the cut locus."""

    @abc.abstractmethod
    def proju(self, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Orthogonal projection of an ambient vector onto T_x (v may carry extra axes
        before the last one only if x is broadcast by the caller)."""

    @abc.abstractmethod
    def projx(self, x: torch.Tensor) -> torch.Tensor:
        """Closest point on the manifold."""

    @abc.abstractmethod
    def transp(self, x: torch.Tensor, y: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Parallel transport of u in T_x to T_y along the minimising geodesic."""

    @abc.abstractmethod
    def dist(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Geodesic distance (...,); finite gradients also at x == y."""

    @abc.abstractmethod
    def random_uniform(self, n: int, *, generator: torch.Generator | None = None,
                       dtype: torch.dtype = torch.float64, center: torch.Tensor | None = None,
                       radius: float = 1.0) -> torch.Tensor:
        """(n, ambient_dim) samples: uniform on compact factors, uniform in the cube
        ``center +- radius`` on Euclidean factors."""

    @abc.abstractmethod
    def tangent_basis(self, x: torch.Tensor) -> torch.Tensor:
        """Orthonormal basis of T_x as rows: (..., dim, n).  Not smooth in x; use it only
        for basis-independent results (a solve whose answer does not depend on it)."""

    # --- differentials --------------------------------------------------------------------
    @abc.abstractmethod
    def expmap_jvp(self, x, u, dx, du):
        """(Exp_x(u), its derivative along frames dx, du (..., k, n)) -> ((..., n), (..., k, n))."""

    @abc.abstractmethod
    def chart_velocity_jvp(self, c, w, xi, dc, dw, dxi, cache=None):
        """F = D Log_c(z)[xi] at z = Exp_c(w) (the chart ODE's right-hand side, paper eq. 4),
        and its derivative along frames (None frames skip the derivative)."""

    def chart_map_jvp(self, c, w, dc, dw):
        """(Exp_c(w), its derivative, a cache that ``chart_velocity_jvp`` may reuse)."""
        return (*self.expmap_jvp(c, w, dc, dw), None)

    def chart_velocity(self, c, w, xi):
        return self.chart_velocity_jvp(c, w, xi, None, None, None)[0]

    def dexp(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """D_u Exp_x(u)[v]: (..., n) x3 -> (..., n)."""
        return self.expmap_jvp(x, u, None, v.unsqueeze(-2))[1].squeeze(-2)

    def dlog(self, x: torch.Tensor, y: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """D_y Log_x(y)[v] for v in T_y: (..., n) x3 -> (..., n)."""
        return self.chart_velocity(x, self.logmap(x, y), v)

    def proju_jvp(self, x, v, dx, dv):
        """proju_x(v) and its derivative along frames; default: linear in v, x-independent."""
        return self.proju(x, v), (None if dv is None else self.proju(x.unsqueeze(-2), dv))

    def output_tangent_jvp(self, x, e, dx, de):
        """The flow network's output e (ambient coordinates) read as a tangent vector at x,
        f = output_tangent_x(e), and its derivative along frames.  Default: proju, which is
        right where the metric is the embedding's (spheres, Euclidean spaces): there |f|_x <=
        |e|, so the flow's speed is bounded by the network's.  A manifold whose metric is not
        (SPD) reads e in an orthonormal frame of its metric instead (``SPD``)."""
        return self.proju_jvp(x, e, dx, de)

    # --- checks ---------------------------------------------------------------------------
    def check_point(self, x: Any, atol: float = 1e-5) -> str | None:
        """The reason why x is not a batch of points on this manifold, or None."""
        if not isinstance(x, torch.Tensor):
            return f"expected a torch.Tensor, got {type(x).__name__}"
        if x.ndim < 1 or x.shape[-1] != self.ambient_dim:
            return (f"expected points with {self.ambient_dim} coordinates on {self}, "
                    f"got shape {tuple(x.shape)}")
        if not torch.isfinite(x).all():
            return "non-finite coordinates"
        return self._check_point(x, atol)

    def _check_point(self, x: torch.Tensor, atol: float) -> str | None:
        return None

    def assert_point(self, x: Any, atol: float = 1e-5) -> None:
        reason = self.check_point(x, atol)
        if reason is not None:
            raise ValueError(f"not a point on {self}: {reason}")

    def check_tangent(self, x: torch.Tensor, v: torch.Tensor, atol: float = 1e-5) -> str | None:
        """The reason why v is not tangent at x, or None."""
        if v.shape[-1] != self.ambient_dim:
            return f"expected {self.ambient_dim} coordinates, got shape {tuple(v.shape)}"
        if not torch.isfinite(v).all():
            return "non-finite coordinates"
        err = (v - self.proju(x, v)).norm(dim=-1)
        scale = 1.0 + v.norm(dim=-1)
        worst = (err / scale).max().item() if err.numel() else 0.0
        if worst > atol:
            return f"normal component {worst:.3g} (relative) exceeds {atol:g}"
        return None

    def factors(self) -> list["Manifold"]:
        return [self]
