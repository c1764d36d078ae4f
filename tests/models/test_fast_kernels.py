"""The fast path's own parts: the polynomial tanh, the lane layout beyond one SIMD block, the
register tiles of a layer at every shape, widths padded to the tiles, and the per-thread work
buffers (reused between calls, never shared between threads).

The agreement with the training path on the paper's manifolds is tests/models/test_fast.py.
"""

import threading

import numpy as np
import pytest
import torch
from test_fast import assert_agrees, states, trained_looking

from models import RSDS
from models.fast import compile_field
from models.fast._mlp_kernels import dense, tanh_into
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


def test_layer_tiles_at_every_shape():
    """One layer over 1-10 lanes and 8-40 units (tiles of 32, 16 and 8 units, lane groups of
    up to 8, and two groups) is the matrix product, with each sum in the scalar order; the
    activated form is tanh(value + bias) and the directions times 1 - tanh^2.  Rows and units
    outside the asked-for block are left alone."""
    rng = np.random.default_rng(40)
    for units in (8, 16, 24, 32, 40):
        for nl in range(1, 11):
            nin = int(rng.integers(1, 34))
            wt = rng.standard_normal((nin + 2, units))
            src = rng.standard_normal((nl + 1, nin + 3))
            dst = np.full((nl + 1, units), 7.0)
            dense(wt, nin, src, nl, dst)
            want = src[:nl, :nin] @ wt[:nin]
            assert np.abs(dst[:nl] - want).max() <= 1e-13 * max(1.0, np.abs(want).max())
            assert np.array_equal(dst[nl:], np.full((1, units), 7.0))


@pytest.mark.parametrize("manifold,att,width", [
    (Sphere(2), [0.0, 0.6, 0.8], 12),
    (Product(Euclidean(3), Sphere(3)), [0.3, -0.2, 0.5, 0.0, 0.0, 0.6, 0.8], 20),
])
def test_widths_that_are_not_a_multiple_of_the_tile(manifold, att, width):
    """Hidden units padded to a multiple of 8 (12 -> 16, 20 -> 24: tiles of 16 and 8) with
    zero weights change nothing: still the training path to 1e-9."""
    model = trained_looking(RSDS(manifold, att, {"width": width}, seed=41), seed=42)
    assert_agrees(model, states(manifold, model.attractor, seed=43, n_uniform=500))


def test_velocity_accepts_any_layout_and_does_not_keep_it():
    """The no-copy path (C-contiguous float64) and the converting one (a strided view, a
    list) give the same velocities; the returned array is new each call."""
    model = trained_looking(RSDS(Sphere(2), [0.0, 0.6, 0.8], {"width": 8}, seed=44), seed=45)
    fast = compile_field(model)
    x = states(Sphere(2), model.attractor, seed=46, n_uniform=50)
    want = fast.velocity(x)
    wide = np.zeros((x.shape[0], 6))
    wide[:, ::2] = x
    assert np.array_equal(fast.velocity(wide[:, ::2]), want)
    assert np.array_equal(fast.velocity(x.tolist()), want)
    again = fast.velocity(x)
    assert again is not want and np.array_equal(again, want)
