#!/usr/bin/env python
"""Re-measure the success rate of saved models with the current library, one JSON line each.

    .venv/bin/python bench/reeval_success.py out/eval_lasa_all/models/*_rsds_s*.rsds

Same starts, schedule and criterion as ``models.success_rate`` (1000 uniform starts, seed 0,
``models.evaluate.default_schedule``, ``models.evaluate.converged``), integrated through the
served fast path (``models.fast``), which equals the training path (tests/models/test_fast.py).
"""

import json
import sys
import time

import torch

import models
from models.evaluate import converged, default_schedule
from models.fast import compile_field

for path in sys.argv[1:]:
    t0 = time.time()
    model = models.load_model(path)
    dt, steps, tol = default_schedule(model)
    g = torch.Generator().manual_seed(0)
    m = model.manifold
    x = m.random_uniform(1000, generator=g, dtype=model.dtype, center=model.attractor, radius=1.0)
    field = compile_field(model)
    for _ in range(steps):
        x = m.projx(m.expmap(x, dt * torch.from_numpy(field.velocity(x.numpy()))))
    ok = converged(model, x, tol)
    print(json.dumps({"model": path.split("/")[-1], "success_rate": float(ok.double().mean()),
                      "dt": dt, "steps": steps, "seconds": round(time.time() - t0, 1)}), flush=True)
