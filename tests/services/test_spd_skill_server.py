"""A skill on SPD(2) served by a real skill server process over real Zenoh: the client gets
symmetric tangent velocities (the model's own), a state that is not positive definite or not
symmetric gets an error reply naming the row, and the server goes on serving.  The registry
serves SPD(2) with the compiled fast path (models/fast), which agrees with the torch path to
1e-9 (tests/models/test_fast_spd.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import models
from clients import InvalidRequest, SkillClient
from models.manifolds import SPD
from services.skill_server.registry import HostedSkill

STARTUP_TIMEOUT = 60.0  # s: the server imports torch
GOAL = torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=torch.float64)  # I, R-LASA's goal rescaled


def spd_model():
    """A small RSDS on SPD(2) with a non-trivial (seeded, untrained) diffeomorphism."""
    model = models.RSDS(SPD(2), GOAL, {"width": 8, "n_centers": 4, "n_charts": 2,
                                       "steps_per_chart": 4}, seed=3)
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        model.magnitude.centers.copy_(SPD(2).random_uniform(4, generator=g, center=GOAL))
        model.magnitude.weights.copy_(0.3 * torch.rand(4, generator=g, dtype=torch.float64))
    model.metadata = {"skill": "stiffness", "version": 1}
    return model


def states(n: int, seed: int = 0) -> np.ndarray:
    g = torch.Generator().manual_seed(seed)
    return SPD(2).random_uniform(n, generator=g, center=GOAL, radius=1.0).numpy()


VELOCITY_ATOL = 1e-9  # the fast path against the torch path (tests/models/test_fast.py)


def test_spd_is_served_on_the_fast_path():
    hosted = HostedSkill.of("stiffness", spd_model(), 1, "test")
    assert hosted.fast is not None  # SPD(2) kernels in models/fast
    x = states(5)
    with torch.no_grad():
        want = hosted.model.velocity(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(hosted.velocity(hosted.check_states(x)), want, rtol=0,
                               atol=VELOCITY_ATOL)


@pytest.fixture
def served(processes, zenoh_env, tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    models.save_model(spd_model(), folder / "stiffness.rsds")
    proc = processes.start("serve", "skill-server", "--models", str(folder), "--no-shipped",
                    name="skill-server")
    client = SkillClient(config=zenoh_env["RSDS_ZENOH_CONFIG"], prefix=zenoh_env["RSDS_PREFIX"],
                         timeout=10.0)
    try:
        client.wait_for(timeout=STARTUP_TIMEOUT)
        yield client, proc
    finally:
        client.close()


@pytest.mark.timeout(120)
def test_spd_skill_over_zenoh(served):
    client, proc = served
    info = client.info("stiffness")
    assert (info.manifold_name, info.ambient_dim, info.dim) == ("SPD2", 4, 3)
    np.testing.assert_array_equal(info.attractor, GOAL.numpy())
    x = states(32)
    xdot = client.velocity("stiffness", x)
    mats = xdot.reshape(-1, 2, 2)
    np.testing.assert_array_equal(mats, mats.transpose(0, 2, 1))  # symmetric: tangent to SPD
    with torch.no_grad():
        want = spd_model().velocity(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(xdot, want, rtol=0, atol=VELOCITY_ATOL)
    # toward the goal: the velocity lowers the distance to I (d/dt dist^2 = -2 <Log_x(I), v>_x)
    m = SPD(2)
    xt = torch.from_numpy(x)
    rate = m.metric(xt, m.logmap(xt, GOAL.expand_as(xt)), torch.from_numpy(xdot))
    assert (rate > 0).all()
    assert np.abs(client.velocity("stiffness", GOAL.numpy())).max() < 1e-12
    # one state takes the server's hot path (the kernel's own check, reused buffers): the same
    np.testing.assert_array_equal(client.velocity("stiffness", x[:1]), xdot[:1])

    bad = x[:4].copy()
    bad[2] = [1.0, 2.0, 2.0, 1.0]  # eigenvalues 3 and -1
    with pytest.raises(InvalidRequest, match=r"state 2 is off SPD2: .*not positive definite"):
        client.velocity("stiffness", bad)
    bad[2] = [1.0, 0.3, 0.1, 1.0]
    with pytest.raises(InvalidRequest, match=r"state 2 is off SPD2: .*not symmetric"):
        client.velocity("stiffness", bad)
    # the server goes on serving, the same answers
    np.testing.assert_array_equal(client.velocity("stiffness", x), xdot)
    assert proc.poll() is None
    assert "no fast path" not in proc.log_path.read_text()  # served by the compiled kernel
