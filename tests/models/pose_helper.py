"""Synthetic pose demonstrations on R^3 x S^3 for the model tests: each a straight line in
R^3 and a rotation about z, both to one goal (the origin and the identity)."""

import torch

from models.manifolds import Euclidean, Product, Sphere

R3S3 = Product(Euclidean(3), Sphere(3))


def line_and_turn_demos(n_demos: int, samples: int, angle0: float):
    """[(x (samples, 7), v (samples, 7))]: demonstration k starts at (0.3, 0.1 k, 0.2) turned
    by angle0 + 0.2 k about z; velocities from Log maps over a unit duration (v = 0 last)."""
    t = torch.linspace(0, 1, samples, dtype=torch.float64)[:, None]
    demos = []
    for k in range(n_demos):
        p = (1 - t) * torch.tensor([0.3, 0.1 * k, 0.2], dtype=torch.float64)
        ang = (1 - t) * (angle0 + 0.2 * k)
        q = torch.cat([torch.zeros_like(t), torch.zeros_like(t), torch.sin(ang / 2),
                       torch.cos(ang / 2)], dim=1)
        x = torch.cat([p, q], dim=1)
        v = torch.zeros_like(x)
        v[:-1] = R3S3.logmap(x[:-1], x[1:]) / (1 / (samples - 1))
        demos.append((x, v))
    return demos
