"""The fast path's own parts: the polynomial tanh, the lane layout beyond one SIMD block, and
the per-thread work buffers (reused between calls, never shared between threads).

The agreement with the training path on the paper's manifolds is tests/models/test_fast.py.
"""

import threading

import numpy as np
import torch
from test_fast import assert_agrees, states, trained_looking

from models import RSDS
from models.fast import compile_field
from models.fast._mlp_kernels import tanh_into
from models.manifolds import Euclidean, Product, Sphere


def test_polynomial_tanh_is_accurate_everywhere():
    """Absolute error <= 4e-16 against numpy's tanh from 0 through the saturation at 19 and
    beyond, odd, and exactly +-1 far out."""
    grid = np.linspace(0, 40, 100_001)
    x = np.concatenate([grid, -grid, np.logspace(-300, 1.5, 5001),
                        -np.logspace(-300, 1.5, 5001), [0.0, 19.0, -19.0, 1e300, -1e300]])
    out = np.empty_like(x)
    tanh_into(x, out, np.empty(x.shape[0], np.int64))
    assert np.abs(out - np.tanh(x)).max() <= 4e-16
    assert np.array_equal(out[x > 20], np.ones((x > 20).sum()))
    assert np.array_equal(out[100_001:200_002], -out[:100_001])  # odd, bit for bit


def test_more_frame_directions_than_one_simd_block():
    """d + 1 > 8 lanes (R^5 x S^4: d = 9) takes two 8-lane blocks; still the training path."""
    manifold = Product(Euclidean(5), Sphere(4))
    att = [0.1, 0.2, -0.3, 0.0, 0.5, 0.0, 0.0, 0.0, 0.6, 0.8]
    model = trained_looking(RSDS(manifold, att, {"width": 16}, seed=31), seed=32)
    assert_agrees(model, states(manifold, model.attractor, seed=33, n_uniform=500))


def test_work_buffers_are_per_thread_and_survive_bad_states():
    """Threads calling one FastField at once get the single-threaded answer; a NaN state
    (a singular row) leaves nothing behind in the reused buffers."""
    model = trained_looking(RSDS(Sphere(2), [0.0, 0.6, 0.8], {"width": 32}, seed=34), seed=35)
    fast = compile_field(model)
    x = states(Sphere(2), model.attractor, seed=36, n_uniform=300)
    want = fast.velocity(x)
    bad = x[:3].copy()
    bad[1] = np.nan
    try:
        fast.velocity(bad)
    except np.linalg.LinAlgError:
        pass
    assert np.array_equal(fast.velocity(x), want)
    got: dict[int, list] = {}

    def run(k: int):
        got[k] = [fast.velocity(x[i:i + 7]) for i in range(0, x.shape[0], 7)]

    threads = [threading.Thread(target=run, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    for k in range(4):
        assert np.array_equal(np.concatenate(got[k]), want)
    with torch.no_grad():
        ref = model.velocity(torch.from_numpy(x)).numpy()
    assert np.abs(want - ref).max() <= 1e-9
