"""Client-side pieces of training, without processes: manifold names, the wire form of demos."""

from __future__ import annotations

import numpy as np
import pytest

from clients import InvalidRequest
from clients.training import Progress, demos_message, manifold_spec
from protocol import decode_array


def test_manifold_names_become_specs():
    assert manifold_spec("S2") == {"type": "sphere", "dim": 2}
    assert manifold_spec("R3xS3") == {"type": "product",
                                      "factors": [{"type": "euclidean", "dim": 3},
                                                  {"type": "sphere", "dim": 3}]}
    assert manifold_spec({"type": "euclidean", "dim": 2}) == {"type": "euclidean", "dim": 2}

    class WithSpec:
        def spec(self):
            return {"type": "sphere", "dim": 3}

    assert manifold_spec(WithSpec()) == {"type": "sphere", "dim": 3}
    with pytest.raises(InvalidRequest, match="names like"):
        manifold_spec("torus")
    with pytest.raises(InvalidRequest):
        manifold_spec(3)


def test_demos_travel_as_arrays():
    x = np.random.default_rng(0).normal(size=(5, 3))
    msg = demos_message([(x, 2 * x), {"positions": x.tolist(), "velocities": x}])
    assert len(msg) == 2
    np.testing.assert_array_equal(decode_array(msg[0]["velocities"]), 2 * x)
    np.testing.assert_array_equal(decode_array(msg[1]["positions"]), x)
    with pytest.raises(InvalidRequest, match="wrap a single pair"):
        demos_message((x, x))
    with pytest.raises(InvalidRequest, match="demonstration 0"):
        demos_message([("not", "numbers")])
    with pytest.raises(InvalidRequest):
        demos_message(5)


def test_progress_from_a_message():
    p = Progress.from_msg({"job": "j", "status": "succeeded", "epoch": 3, "epochs": 3, "loss": 0.5,
                           "eta_s": 0.0, "message": "ok", "model_version": 4})
    assert p.done and p.model_version == 4 and p.loss == 0.5
    q = Progress.from_msg({"job": "j", "status": "running", "epoch": None, "epochs": 10,
                           "loss": None, "eta_s": None})
    assert not q.done and q.epoch == 0 and q.loss is None and q.model_version is None
