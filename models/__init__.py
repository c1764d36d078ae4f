"""RSDS learning library: manifolds, neural manifold ODE diffeomorphism, exact pullback,
Riemannian RBF magnitude, training, baselines, and safe ``.rsds`` model files.

>>> from models import RSDS, TrainSettings, train, save_model, load_model
>>> from models.manifolds import Euclidean, Sphere, Product, pose_manifold
"""

from .demos import common_goal, validate_demos
from .evaluate import converged, default_schedule, rollout, success_rate
from .modelfile import ModelFileError, load_model, model_from_bytes, model_to_bytes, save_model
from .rsds import MODEL_KINDS, RSDS, EuclideanFlow, build_model
from .training import TrainSettings, train

__all__ = ["RSDS", "EuclideanFlow", "MODEL_KINDS", "build_model", "TrainSettings", "train",
           "validate_demos", "common_goal", "save_model", "load_model", "model_to_bytes",
           "model_from_bytes", "ModelFileError", "rollout", "success_rate", "default_schedule",
           "converged"]
