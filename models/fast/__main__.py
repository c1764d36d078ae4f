"""``python -m models.fast``: compile the fast-path kernels into numba's disk cache.

Run once per environment (``make install`` and the Dockerfile do), so that a service's first
model load takes a fraction of a second instead of the ~20 s of a cold compile.
"""

import time

import numpy as np

from models import RSDS, EuclideanFlow
from models.fast import compile_field
from models.manifolds import SPD, Sphere, pose_manifold

t0 = time.perf_counter()
pose = pose_manifold()
for model in (RSDS(Sphere(2), [0.0, 0.0, 1.0], {"width": 4}),
              RSDS(pose, [0.5, 0, 0.4, 1, 0, 0, 0], {"width": 4, "solver": "rk4"}),
              RSDS.geodesic(pose, [0.5, 0, 0.4, 1, 0, 0, 0]),
              EuclideanFlow(Sphere(2), [0.0, 0.0, 1.0], {"width": 4}, projected=True),
              RSDS(SPD(2), [1.0, 0.0, 0.0, 1.0], {"width": 4})):
    x = model.attractor.numpy()[None, :] + 0.0
    field = compile_field(model)
    field.velocity(np.ascontiguousarray(x))
    wire = np.frombuffer(x.tobytes(), np.float64).reshape(x.shape)  # read-only, as a request's
    for states in (x, wire):  # numba compiles one version per writability
        field.normalise_into(states, 1e-4, np.empty_like(x))
print(f"fast-path kernels ready ({time.perf_counter() - t0:.1f} s)")
