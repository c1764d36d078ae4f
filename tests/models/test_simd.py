"""The MLP's register tiles (models/fast/_simd.py): the shapes fit the CPU's registers, and the
layer product is the plain sum on every shape this CPU uses."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from models.fast import _simd
from models.fast._mlp_kernels import dense, padded

REPO = Path(__file__).resolve().parents[2]


@njit(cache=False)
def _layer(wt, nin, src, nl, dst):
    dense(wt, nin, src, nl, dst)


def test_tiles_fit_the_registers_and_keep_the_avx512_shapes():
    # AVX-512: the 16-accumulator tiles measured there, unchanged
    assert _simd.tile_shapes(8) == [(nv, lg) for nv in (1, 2, 4) for lg in range(1, 9)
                                    if nv * lg <= 16]
    # AVX2 (16 registers of 4 doubles): accumulators + one lane's weights + a broadcast <= 16
    avx2 = _simd.tile_shapes(4)
    assert max(lg for nv, lg in avx2 if nv == 1) == 6
    assert max(lg for nv, lg in avx2 if nv == 2) == 2
    assert all(nv != 4 for nv, _ in avx2)
    assert _simd.SHAPES == _simd.tile_shapes(_simd.VEC)


@pytest.mark.parametrize("nl", range(1, 9))
@pytest.mark.parametrize("units", [8, 16, 24, 32, 40, 64])
def test_layer_is_the_matrix_product_on_every_tile(nl, units):
    rng = np.random.default_rng(100 * nl + units)
    nin = 13
    wt = rng.normal(size=(nin + 2, padded(units)))  # rows beyond nin must not be read
    src = rng.normal(size=(nl + 1, nin + 3))
    dst = np.full((nl + 1, padded(units)), 7.0)  # the lane beyond nl must stay as it was
    _layer(wt, nin, src, nl, dst)
    np.testing.assert_allclose(dst[:nl], src[:nl, :nin] @ wt[:nin], rtol=0, atol=1e-13)
    assert np.all(dst[nl] == 7.0)


@pytest.mark.parametrize(("features", "vec"), [("+avx2,+fma,-avx512f", 4),
                                               ("+avx2,+fma,+avx512f", 8)])
def test_the_register_width_follows_the_cpu_numba_compiles_for(features, vec):
    # $NUMBA_CPU_FEATURES is numba's own override of the host's features: the tiles follow it
    code = "from models.fast import _simd; print(_simd.VEC, len(_simd.SHAPES))"
    env = {**os.environ, "NUMBA_CPU_FEATURES": features}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True,
                         text=True, timeout=120, check=True).stdout.split()
    assert int(out[0]) == vec
    assert int(out[1]) == len(_simd.tile_shapes(vec))
