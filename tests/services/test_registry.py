"""The skill server's serving path without a network: HostedSkill.reply against the model's
own torch velocity (the training path), on the built-in and the shipped learned skill."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from protocol import ProtocolError, decode, decode_array, encode, encode_array
from services.skill_server.registry import SCRATCH_MAX_STATES, SkillRegistry, builtin_skills

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "skills" / "shipped"
# The compiled kernels (models/fast) against the torch model: the same maths in another order.
VELOCITY_ATOL = 1e-9  # in the model's velocity units (speed ~ 1), as tests/models/test_fast.py


@pytest.fixture(scope="module")
def registry():
    reg = SkillRegistry()
    for name, model in builtin_skills().items():
        reg.offer(name, model, model.metadata["version"], "builtin")
    assert reg.load_dir(SHIPPED) >= 1
    return reg


def poses(n: int, seed: int, drift: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= 1.0 + drift * rng.uniform(-1, 1, size=(n, 1))
    return np.concatenate([rng.uniform([0.3, -0.3, 0.1], [0.7, 0.3, 0.6], size=(n, 3)), q], axis=1)


def on_the_wire(x: np.ndarray) -> np.ndarray:
    """x as the server decodes it from a request: a read-only view of the payload."""
    return decode_array(decode(encode({"x": encode_array(x)}))["x"], "x")


@pytest.mark.parametrize("skill", ["geodesic", "grasp"])
@pytest.mark.parametrize("shape", [(7,), (1, 7), (5, 7), (SCRATCH_MAX_STATES, 7),
                                   (SCRATCH_MAX_STATES + 1, 7)])
def test_reply_equals_the_training_path(registry, skill, shape):
    hosted = registry.get(skill)
    x = poses(int(np.prod(shape)) // 7, seed=len(shape) + shape[0], drift=5e-5).reshape(shape)
    for states in (on_the_wire(x), on_the_wire(x.astype(np.float32))):
        reply = decode(hosted.reply(states))
        with torch.no_grad():  # the states as the model sees them: in float64, on the manifold
            on_manifold = hosted.model.manifold.projx(torch.from_numpy(x.reshape(-1, 7).astype(
                states.dtype).astype(np.float64)))
            expected = hosted.model.velocity(on_manifold).numpy()
        assert reply["skill"] == skill and reply["model_version"] == hosted.version
        xdot = decode_array(reply["xdot"], "xdot")
        assert xdot.shape == expected.shape and xdot.dtype == expected.dtype
        np.testing.assert_allclose(xdot, expected, rtol=0, atol=VELOCITY_ATOL)
        assert np.abs(xdot).max() > 1e-3  # away from the goal: a real velocity


def test_reused_buffers_do_not_leak_between_replies(registry):
    hosted = registry.get("grasp")
    a, b = poses(1, seed=1), poses(1, seed=2)
    ra, rb = hosted.reply(on_the_wire(a)), hosted.reply(on_the_wire(b))
    va, vb = (decode_array(decode(r)["xdot"]) for r in (ra, rb))
    np.testing.assert_allclose(va, hosted.velocity(hosted.check_states(a)), atol=1e-12, rtol=0)
    np.testing.assert_allclose(vb, hosted.velocity(hosted.check_states(b)), atol=1e-12, rtol=0)
    assert not np.allclose(va, vb)


def test_a_large_batch_is_split_over_the_cores_with_the_same_result(registry):
    hosted = registry.get("grasp")
    x = hosted.check_states(poses(1000, seed=3))
    assert np.array_equal(hosted.velocity(x), hosted.fast.velocity(x))  # one thread: the same
    served = decode_array(decode(hosted.reply(on_the_wire(x)))["xdot"], "xdot")
    with torch.no_grad():
        expected = hosted.model.velocity(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(served, expected, rtol=0, atol=VELOCITY_ATOL)


def test_real_time_mode_keeps_a_batch_on_one_core():
    child = ("import os; from realtime import set_realtime_priority; "
             "from services.skill_server.registry import BATCH_THREADS, _batch_threads; "
             "before = _batch_threads(); ok = set_realtime_priority(5); "
             "print(before == BATCH_THREADS, ok, _batch_threads())")
    out = subprocess.run([sys.executable, "-c", child], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    normal, fifo, threads = out.stdout.split()
    assert normal == "True"
    if fifo == "True":  # permitted here (root): under SCHED_FIFO a batch uses one thread
        assert threads == "1"


BAD = [
    ("NaN in row 2", lambda x: x.__setitem__((2, 1), np.nan), "state 2 contains NaN or Inf"),
    ("Inf in row 0", lambda x: x.__setitem__((0, 4), -np.inf), "state 0 contains NaN or Inf"),
    ("non-unit quaternion in row 3", lambda x: x.__setitem__((3, 6), x[3, 6] + 0.01),
     "state 3 is off R3xS3"),
]


@pytest.mark.parametrize("case, spoil, words", BAD, ids=[c[0] for c in BAD])
def test_reply_refuses_what_check_states_refuses(registry, case, spoil, words):
    hosted = registry.get("grasp")
    x = poses(5, seed=3)
    spoil(x)
    with pytest.raises(ProtocolError) as fast_err:
        hosted.reply(on_the_wire(x))
    with pytest.raises(ProtocolError) as general_err:
        hosted.check_states(x)
    assert words in fast_err.value.message
    assert fast_err.value.message == general_err.value.message
