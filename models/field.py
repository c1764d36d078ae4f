"""The latent canonical field, the Riemannian RBF magnitude and k-means on a manifold.

Paper eq. 5 and appendix E:  xdot = k(x) * phi(d) * u / |u|,  u = D psi*(y) g_n(y),
with g_n(y) = Log_y(y*) / |Log_y(y*)|, r = |Log_y(y*)|, and (our addition, docs/models.md section 4)
phi(d) = tanh(d(x, x*) / goal_radius), a smooth factor that is 0 only at the attractor so that a
robot does not chatter at the goal; it keeps dV/dt < 0 wherever r > 0.
"""

from __future__ import annotations

import torch
from torch import nn

from .manifolds import Manifold
from .manifolds.euclidean import safe_norm


def safe_normalize(v: torch.Tensor) -> torch.Tensor:
    """v / |v| over the last axis, 0 (with zero gradient) where v = 0."""
    n = safe_norm(v, keepdim=True)
    return v / torch.where(n > 0, n, torch.ones_like(n))


def canonical_field(manifold: Manifold, y: torch.Tensor, y_star: torch.Tensor):
    """(g_n(y), r): the unit geodesic direction towards y* (0 at y*) and the distance r."""
    lg = manifold.logmap(y, y_star.expand_as(y))
    r = safe_norm(lg)
    return safe_normalize(lg), r


def goal_factor(r: torch.Tensor, goal_radius: float) -> torch.Tensor:
    """tanh(r / goal_radius): 0 at the attractor, > 0 elsewhere, ~1 beyond ~2 radii."""
    return torch.tanh(r / goal_radius)


class RBFMagnitude(nn.Module):
    """k(x) = speed * exp(kappa(x)),
    kappa = kappa_max * tanh(sum_i w_i exp(-(d(x, c_i) / s_i)^2) / kappa_max).

    The tanh keeps kappa within +-kappa_max (so k within speed * exp(+-kappa_max)), and far
    from every centre kappa -> 0, so k -> speed (the typical demonstrated speed).  ``dist`` is
    the Riemannian distance of ``manifold`` (the Euclidean one for the EuclideanFlow baseline).
    """

    def __init__(self, manifold: Manifold, n_centers: int, *, speed: float, kappa_max: float,
                 dtype=torch.float64):
        super().__init__()
        self.manifold = manifold
        self.speed = float(speed)
        self.kappa_max = float(kappa_max)
        self.register_buffer("centers", torch.zeros(n_centers, manifold.ambient_dim, dtype=dtype))
        self.log_sigma = nn.Parameter(torch.zeros(n_centers, dtype=dtype))
        self.weights = nn.Parameter(torch.zeros(n_centers, dtype=dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (N, n) -> k (N,)."""
        if self.centers.shape[0] == 0:
            return torch.full(x.shape[:-1], self.speed, dtype=x.dtype, device=x.device)
        d = self.manifold.dist(x.unsqueeze(-2), self.centers)  # (N, K)
        act = torch.exp(-(d / torch.exp(self.log_sigma)) ** 2)
        kappa = self.kappa_max * torch.tanh((act * self.weights).sum(-1) / self.kappa_max)
        return self.speed * torch.exp(kappa)


def frechet_mean(manifold: Manifold, x: torch.Tensor, init: torch.Tensor, iters: int = 20):
    """Karcher mean of the rows of x (M, n), started at init (n,), by Exp of the mean Log."""
    c = init
    for _ in range(iters):
        step = manifold.logmap(c.expand_as(x), x).mean(0)
        c = manifold.expmap(c, step)
        if step.norm() < 1e-12:
            break
    return c


def kmeans(manifold: Manifold, x: torch.Tensor, k: int, *, generator: torch.Generator,
           iters: int = 30) -> tuple[torch.Tensor, torch.Tensor]:
    """Riemannian k-means (k-means++ seeding, geodesic distances, Karcher-mean updates).

    x (M, n) -> (centers (k, n), spread (k,)): spread is each cluster's RMS distance to its
    centre (the median spread for clusters of one point), used to initialise RBF widths.
    """
    x = x.detach()
    m = x.shape[0]
    k = min(k, m)
    first = torch.randint(m, (1,), generator=generator).item()
    centers = [x[first]]
    d2 = manifold.dist(x, x[first].expand_as(x)) ** 2
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else torch.full_like(d2, 1.0 / m)
        idx = torch.multinomial(p, 1, generator=generator).item()
        centers.append(x[idx])
        d2 = torch.minimum(d2, manifold.dist(x, x[idx].expand_as(x)) ** 2)
    c = torch.stack(centers)
    for _ in range(iters):
        assign = manifold.dist(x.unsqueeze(1), c.unsqueeze(0)).argmin(1)
        new = c.clone()
        for j in range(k):
            members = x[assign == j]
            if len(members):
                new[j] = frechet_mean(manifold, members, c[j], iters=5)
        moved = manifold.dist(new, c).max()
        c = new
        if moved < 1e-10:
            break
    assign = manifold.dist(x.unsqueeze(1), c.unsqueeze(0)).argmin(1)
    d = manifold.dist(x, c[assign])
    spread = torch.zeros(k, dtype=x.dtype)
    counts = torch.zeros(k, dtype=x.dtype)
    spread.index_add_(0, assign, d**2)
    counts.index_add_(0, assign, torch.ones_like(d))
    spread = torch.sqrt(spread / counts.clamp_min(1))
    valid = spread > 0
    fill = spread[valid].median() if valid.any() else torch.tensor(1.0, dtype=x.dtype)
    return c, torch.where(valid, spread, fill)
