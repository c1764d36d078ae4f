"""The far-field prior: away from the demonstrations, the learned field should head for the
goal about as the geodesic field does (docs/models.md section 5).

Why: the velocity MSE sees the field only at the demonstrated samples.  Between and beyond
them psi extrapolates as its weights happen to, and a start a few centimetres off the
demonstrations can then take a long detour (measured on the shipped draw skill: a start 6 cm
from the goal travelled 32 cm, because the field led it back to where the V begins).  Every
such field is still stable (any weights are); this prior only makes it sensible there.

Points: ``n`` samples, each a random demonstration sample moved by a random tangent vector of
length up to 4 ``radius`` (uniform in the tangent ball, ambient coordinates), fixed for the
whole training (seeded).  A point's weight rho grows from 0 at distance ``radius`` from the
nearest demonstration sample to 1 at twice that (a smoothstep): inside that tube the
velocity MSE alone decides, so that the prior does not pull the field off the data's own
spread (a held-out demonstration of the draw task lies 3-5 cm from the training ones);
points within two goal radii of the goal, where the direction to the goal is ill-defined,
get weight 0.

The loss is the weighted mean of |v/|v| - Log_x(x*)/|Log_x(x*)||^2 times speed^2 / (ambient
coordinates): a direction error at the demonstrations' median speed, in the units of the
velocity MSE, so that a weight of 1 puts the two on one scale.

The other target, ``demos``: the same points ask for the direction of their nearest
demonstration sample, transported to them, inside the tube too.  Why: the held-out
demonstrations of LASA lie beside the training ones (on 29 of the 30 shapes within 1.7
``radius``), and a path started there should run beside them; the goal's direction pulled
those paths off the shape where it curves away from the goal (issue 15, docs/results.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .field import safe_normalize
from .manifolds import Manifold

__all__ = ["FAR_TARGETS", "FarField", "far_field_points", "far_field_loss"]

FAR_TARGETS = ("goal", "demos")


@dataclass(frozen=True)
class FarField:
    """The prior's points (n, ambient), their weights (n,) and the unit directions asked for at
    them (n, ambient): the goal's, or the nearest demonstration sample's (``target``)."""

    points: torch.Tensor
    weights: torch.Tensor
    target: torch.Tensor


def far_field_points(manifold: Manifold, xs: torch.Tensor, goal: torch.Tensor, *, n: int,
                     radius: float, goal_radius: float, generator: torch.Generator,
                     vs: torch.Tensor | None = None, target: str = "goal") -> FarField:
    """The fixed points of the prior around the demonstration samples ``xs`` (T, ambient).

    target "goal": beyond ``radius`` from the data a point asks for the goal's direction.
    target "demos" (with the demonstrated velocities ``vs``): every point asks for the
    direction of its nearest sample, transported to it; points whose nearest sample is at rest
    get weight 0."""
    if target not in FAR_TARGETS:
        raise ValueError(f"far-field target {target!r}: one of {FAR_TARGETS}")
    if target == "demos" and (vs is None or vs.shape != xs.shape):
        raise ValueError("far-field target 'demos' needs the demonstrated velocities, one a "
                         "sample")
    dtype = xs.dtype
    base = xs[torch.randint(0, xs.shape[0], (n,), generator=generator)]
    u = manifold.proju(base, torch.randn(base.shape, generator=generator, dtype=dtype))
    unit = safe_normalize(u)
    reach = 4 * radius * torch.rand(n, 1, generator=generator, dtype=dtype) ** (1 / manifold.dim)
    points = manifold.projx(manifold.expmap(base, reach * unit))
    d_data, nearest = manifold.dist(points.unsqueeze(1), xs.unsqueeze(0)).min(dim=1)
    if target == "demos":
        speed = vs.norm(dim=-1)
        directions = safe_normalize(manifold.transp(xs[nearest], points, vs[nearest]))
        weights = (speed[nearest] > 1e-3 * speed.median()).to(dtype)
    else:
        directions = safe_normalize(manifold.logmap(points, goal.expand_as(points)))
        s = ((d_data - radius) / radius).clamp(0.0, 1.0)
        weights = s * s * (3 - 2 * s)
    d_goal = manifold.dist(points, goal.expand_as(points))
    weights = torch.where(d_goal > 2 * goal_radius, weights, torch.zeros_like(weights))
    return FarField(points, weights, directions)


def far_field_loss(model, far: FarField, speed: float) -> torch.Tensor:
    """The prior's loss for the model's current weights (differentiable)."""
    v = safe_normalize(model.velocity(far.points))
    err = ((v - far.target) ** 2).sum(-1)
    return speed ** 2 * (far.weights * err).sum() / (far.weights.sum().clamp_min(1e-12)
                                                       * far.points.shape[-1])
