"""RSDS learning library: manifolds, neural manifold ODE diffeomorphism, exact pullback,
Riemannian RBF magnitude, training, baselines, and safe ``.rsds`` model files.

>>> from models import RSDS, train, save_model, load_model
>>> from models.manifolds import Euclidean, Sphere, Product
"""

from .evaluate import rollout, success_rate
from .modelfile import ModelFileError, load_model, model_from_bytes, model_to_bytes, save_model
from .rsds import RSDS, EuclideanFlow
from .training import train

__all__ = ["RSDS", "EuclideanFlow", "train", "save_model", "load_model", "model_to_bytes",
           "model_from_bytes", "ModelFileError", "rollout", "success_rate"]
