"""Manifolds: Euclidean R^n, spheres S^d, products; one module each under one base class.

>>> from models.manifolds import Euclidean, Sphere, Product, manifold_from_spec, pose_manifold
>>> pose = pose_manifold()       # Product(Euclidean(3), Sphere(3)): "R3xS3", 7 coordinates, dim 6
>>> manifold_from_spec(pose.spec()) == pose
True
"""

from .base import ON_MANIFOLD_ATOL, Manifold, inner, manifold_from_spec, register
from .euclidean import Euclidean
from .product import Product, pose_manifold
from .spd import SPD
from .sphere import Sphere

__all__ = ["Manifold", "Euclidean", "Sphere", "SPD", "Product", "pose_manifold",
           "manifold_from_spec", "register", "inner", "ON_MANIFOLD_ATOL"]
