"""The fast inference path: a trained model's velocity field compiled with numba.

>>> from models.fast import compile_field
>>> field = compile_field(model)          # ValueError if the model is not supported
>>> v = field.velocity(x)                 # x: (N, n) float64 numpy -> (N, n)

Same maths as ``model.velocity`` (agrees to 1e-9 in float64), no torch at query time.
"""

from .field import FastField, compile_field

__all__ = ["FastField", "compile_field"]
