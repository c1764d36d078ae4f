"""Skills on SPD(2) and SPD(3) served by a real skill server process over real Zenoh: the client
gets symmetric tangent velocities (the model's own), a state that is not positive definite or
not symmetric gets an error reply naming the row, and the server goes on serving.  The
registry serves both with the compiled fast path (models/fast: SPD(2)'s closed forms, the
general-n kernels for SPD(3)), which agrees with the torch path to 1e-9
(tests/models/test_fast_spd.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import models
from clients import InvalidRequest, SkillClient
from models.manifolds import SPD
from services.skill_server.registry import HostedSkill

STARTUP_TIMEOUT = 60.0  # s: the server imports torch


def goal(n: int) -> torch.Tensor:
    """I (R-LASA's goal rescaled, for n = 2)."""
    return torch.eye(n, dtype=torch.float64).reshape(-1)


def spd_model(n: int = 2):
    """A small RSDS on SPD(n) with a non-trivial (seeded, untrained) diffeomorphism."""
    model = models.RSDS(SPD(n), goal(n), {"width": 8, "n_centers": 4, "n_charts": 2,
                                          "steps_per_chart": 4}, seed=3)
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        model.magnitude.centers.copy_(SPD(n).random_uniform(4, generator=g, center=goal(n)))
        model.magnitude.weights.copy_(0.3 * torch.rand(4, generator=g, dtype=torch.float64))
    model.metadata = {"skill": "stiffness", "version": 1}
    return model


def states(k: int, n: int = 2, seed: int = 0) -> np.ndarray:
    g = torch.Generator().manual_seed(seed)
    return SPD(n).random_uniform(k, generator=g, center=goal(n), radius=1.0).numpy()


VELOCITY_ATOL = 1e-9  # the fast path against the torch path (tests/models/test_fast.py)


@pytest.mark.parametrize("n", [2, 3])
def test_spd_is_served_on_the_fast_path(n):
    hosted = HostedSkill.of("stiffness", spd_model(n), 1, "test")
    assert hosted.fast is not None  # SPD kernels in models/fast
    x = states(5, n)
    with torch.no_grad():
        want = hosted.model.velocity(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(hosted.velocity(hosted.check_states(x)), want, rtol=0,
                               atol=VELOCITY_ATOL)


@pytest.fixture(params=[2, 3], ids=["SPD2", "SPD3"])
def served(request, processes, zenoh_env, tmp_path):
    n = request.param
    folder = tmp_path / "models"
    folder.mkdir()
    models.save_model(spd_model(n), folder / "stiffness.rsds")
    proc = processes.start("serve", "skill-server", "--models", str(folder), "--no-shipped",
                    name="skill-server")
    client = SkillClient(config=zenoh_env["RSDS_ZENOH_CONFIG"], prefix=zenoh_env["RSDS_PREFIX"],
                         timeout=10.0)
    try:
        client.wait_for(timeout=STARTUP_TIMEOUT)
        yield client, proc, n
    finally:
        client.close()


@pytest.mark.timeout(120)
def test_spd_skill_over_zenoh(served):
    client, proc, n = served
    info = client.info("stiffness")
    assert (info.manifold_name, info.ambient_dim, info.dim) == (f"SPD{n}", n * n,
                                                                n * (n + 1) // 2)
    np.testing.assert_array_equal(info.attractor, goal(n).numpy())
    x = states(32, n)
    xdot = client.velocity("stiffness", x)
    mats = xdot.reshape(-1, n, n)
    np.testing.assert_array_equal(mats, mats.transpose(0, 2, 1))  # symmetric: tangent to SPD
    with torch.no_grad():
        want = spd_model(n).velocity(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(xdot, want, rtol=0, atol=VELOCITY_ATOL)
    # toward the goal: the velocity lowers the distance to I (d/dt dist^2 = -2 <Log_x(I), v>_x)
    m = SPD(n)
    xt = torch.from_numpy(x)
    rate = m.metric(xt, m.logmap(xt, goal(n).expand_as(xt)), torch.from_numpy(xdot))
    assert (rate > 0).all()
    assert np.abs(client.velocity("stiffness", goal(n).numpy())).max() < 1e-12
    # one state takes the server's hot path (the kernel's own check, reused buffers): the same
    np.testing.assert_array_equal(client.velocity("stiffness", x[:1]), xdot[:1])

    bad = x[:4].copy()
    indefinite = np.eye(n)
    indefinite[0, 1] = indefinite[1, 0] = 2.0  # eigenvalues 3 and -1 in the leading block
    bad[2] = indefinite.ravel()
    with pytest.raises(InvalidRequest, match=rf"state 2 is off SPD{n}: .*not positive definite"):
        client.velocity("stiffness", bad)
    asymmetric = np.eye(n)
    asymmetric[0, 1], asymmetric[1, 0] = 0.3, 0.1
    bad[2] = asymmetric.ravel()
    with pytest.raises(InvalidRequest, match=rf"state 2 is off SPD{n}: .*not symmetric"):
        client.velocity("stiffness", bad)
    # the server goes on serving, the same answers
    np.testing.assert_array_equal(client.velocity("stiffness", x), xdot)
    assert proc.poll() is None
    assert "no fast path" not in proc.log_path.read_text()  # served by the compiled kernel
