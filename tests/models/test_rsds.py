"""The RSDS field: tangency, the geodesic skill, the discrete-time Lyapunov guarantee for any
weights, convergence of a trained model, and the Euclidean baselines."""

import math

import pytest
import torch

from models import RSDS, EuclideanFlow, rollout, success_rate, train
from models.evaluate import goal_rate
from models.manifolds import Euclidean, Product, Sphere

R3S3 = Product(Euclidean(3), Sphere(3))
CASES = {
    "S2": (Sphere(2), [0.0, 0.0, 1.0]),
    "R3": (Euclidean(3), [0.1, -0.2, 0.3]),
    "R3xS3": (R3S3, [0.4, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0]),
}


def _att(name):
    return torch.tensor(CASES[name][1], dtype=torch.float64)


def _starts(m, att, n, seed):
    return m.random_uniform(n, generator=torch.Generator().manual_seed(seed), center=att,
                            radius=1.0)


def _random_magnitude(model, seed):
    """Arbitrary RBF weights in [0, 0.3] on arbitrary centres: k in [speed, ~3 speed]."""
    g = torch.Generator().manual_seed(seed)
    mag = model.magnitude
    with torch.no_grad():
        mag.centers.copy_(model.manifold.random_uniform(mag.centers.shape[0], generator=g,
                                                        center=model.attractor))
        mag.weights.copy_(0.3 * torch.rand(mag.weights.shape, generator=g,
                                           dtype=mag.weights.dtype))
        mag.log_sigma.copy_(torch.randn(mag.log_sigma.shape, generator=g,
                                        dtype=torch.float64) * 0.5)


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("seed", [0, 1])
def test_velocities_are_tangent_and_zero_at_attractor(name, seed):
    m = CASES[name][0]
    att = _att(name)
    x = _starts(m, att, 128, seed)
    models = [RSDS(m, att, seed=seed), RSDS.geodesic(m, att),
              EuclideanFlow(m, att, projected=True, seed=seed)]
    _random_magnitude(models[0], seed)
    for model in models:
        with torch.no_grad():
            v = model.velocity(x)
            assert torch.isfinite(v).all()
            assert m.check_tangent(x, v, atol=1e-12) is None, model.kind
            assert model.velocity(att[None]).abs().max() < 1e-12


def test_velocity_finite_at_cut_locus():
    s2 = Sphere(2)
    att = _att("S2")
    for model in (RSDS(s2, att), RSDS.geodesic(s2, att)):
        with torch.no_grad():
            v = model.velocity(torch.stack([-att, model.inverse(-model.psi(att[None]))[0]]))
        assert torch.isfinite(v).all()


def test_geodesic_field():
    att = _att("R3xS3")
    model = RSDS.geodesic(R3S3, att, speed=0.2, goal_radius=0.05)
    x = _starts(R3S3, att, 64, 0)
    with torch.no_grad():
        v = model.velocity(x)
    lg = R3S3.logmap(x, att.expand_as(x))
    d = lg.norm(dim=-1, keepdim=True)
    assert torch.allclose(v, 0.2 * torch.tanh(d / 0.05) * lg / d, atol=1e-12)
    assert torch.allclose(model.psi(x), x) and model.attractor.shape == (7,)
    # it converges, without chattering, to the attractor
    traj = rollout(model, x[:8], dt=0.05, steps=400)
    dist = R3S3.dist(traj, att.expand_as(traj))
    assert dist[-1].max() < 1e-6
    assert (dist[1:] <= dist[:-1] + 1e-12).all()


# The guarantee for any weights: V(x) = |Log_{y*} psi(x)|^2 decreases along Exp-map Euler
# rollouts.  Step: dt = 0.04 with speeds in [1, ~3] -> steps of at most ~0.12 (radians on
# S^2), small against the field's length scales at these (untrained) weights; 150 steps give
# a horizon of 6 time units, enough for geodesic distances up to pi (S^2) and ~3.6 (R3xS3).
LYAP_DT = 0.04
LYAP_STEPS = 150
LYAP_STARTS = 200


@pytest.mark.parametrize("name", ["S2", "R3xS3"])
def test_lyapunov_decreases_along_rollouts_of_untrained_rsds(name):
    m, att = CASES[name][0], _att(name)
    model = RSDS(m, att, {"n_centers": 8}, seed=3)
    _random_magnitude(model, 3)
    x0 = _starts(m, att, LYAP_STARTS, 5)
    traj = rollout(model, x0, LYAP_DT, LYAP_STEPS)  # (S+1, N, n)
    with torch.no_grad():
        y = model.psi(traj.reshape(-1, m.ambient_dim)).reshape(traj.shape)
        y_star = model.latent_attractor
        v_lyap = m.logmap(y_star.expand_as(y), y).norm(dim=-1) ** 2  # (S+1, N)
        step = LYAP_DT * model.velocity(traj[:-1].reshape(-1, m.ambient_dim)).norm(dim=-1)
    step = step.reshape(v_lyap[:-1].shape)
    d = m.dist(traj, att.expand_as(traj))
    # not yet within one step of the attractor (nor at float64 resolution around it)
    outside = d[:-1] > step.clamp_min(1e-8)
    dec = v_lyap[1:] < v_lyap[:-1]
    bad = outside & ~dec
    assert not bad.any(), f"V increased at {int(bad.sum())} (step, start) pairs"
    assert (v_lyap[1:] <= v_lyap[:-1] + 1e-12).all()
    assert d[-1].max() < 1e-3, f"not all rollouts reached the attractor: {d[-1].max():.3g}"


def test_trained_model_converges_from_all_uniform_starts(trained_gshape):
    """100% of 1000 uniform starts on S^2 reach the attractor (a few hundred epochs only).

    Step: Euler converges at the goal for dt * lam < 2 (lam = goal_rate, the linearised rate
    at the attractor); dt = 1.5 / lam.  Horizon: 4 pi / speed, the study's success metric's
    (docs/metrics.md), two great circles at the far-field speed.  (With one, 4.9% of this
    flow-scaled fixture's starts were still on their way, 0.54 rad out at worst: the learned
    magnitude is slow where the demonstrations start at rest; with two or three, all are
    within 1e-15.)  Tolerance 0.05 rad (one goal radius)."""
    model = trained_gshape
    dt = 1.5 / goal_rate(model)
    steps = math.ceil(4 * math.pi / model.hyper["speed"] / dt)
    rate, x0, d = success_rate(model, n_starts=1000, seed=0, dt=dt, steps=steps,
                               tol=0.05, return_final=True)
    assert rate == 1.0, f"{rate:.3f}; worst final distance {d.max():.3g}"
    assert model.metadata["validation_velocity_mse"] < 0.1


@pytest.fixture(scope="module")
def euclidean_flows(gshape_demos):
    s2 = Sphere(2)
    kw = dict(epochs=20, samples_per_demo=20, progress=False)
    return (train(gshape_demos[:6], s2, method="euclidean_flow", **kw),
            train(gshape_demos[:6], s2, method="projected_euclidean_flow", **kw))


def test_euclidean_baseline_leaves_sphere_projected_does_not(euclidean_flows, gshape_demos):
    plain, projected = euclidean_flows
    assert plain.kind == "euclidean_flow" and projected.kind == "projected_euclidean_flow"
    x0 = torch.cat([gshape_demos[6][0][::100], Sphere(2).random_uniform(
        32, generator=torch.Generator().manual_seed(0))])
    off_plain = (rollout(plain, x0, 0.05, 100).norm(dim=-1) - 1).abs().max()
    off_proj = (rollout(projected, x0, 0.05, 100).norm(dim=-1) - 1).abs().max()
    assert off_plain > 1e-2
    assert off_proj < 1e-12
