"""Manifolds: Euclidean R^n, spheres S^d, products; one module each under one base class.

>>> from models.manifolds import Euclidean, Sphere, Product, manifold_from_spec
>>> pose = Product(Euclidean(3), Sphere(3))        # "R3xS3", 7 coordinates, dim 6
>>> manifold_from_spec(pose.spec()) == pose
True
"""

from .base import Manifold, inner, manifold_from_spec, register
from .euclidean import Euclidean
from .product import Product
from .sphere import Sphere

__all__ = ["Manifold", "Euclidean", "Sphere", "Product", "manifold_from_spec", "register",
           "inner"]
