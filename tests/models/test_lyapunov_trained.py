"""The guarantee on *trained* models: V(x) = |Log_{y*}(psi(x))|^2 decreases along Exp-map Euler
rollouts of the field the code computes, on a LASA shape on S^2 (trained in conftest) and on the
shipped grasp skill on R^3 x S^3 (trained on robot demonstrations, skills/shipped/grasp.rsds).

Step: Euler is a contraction at the goal for dt * lam < 2 (lam = goal_rate, the linearised rate
at the attractor), and V decreases along a step when the step is small against the field's
length scales; dt = 0.5 / lam is a quarter of that bound.
"""

from pathlib import Path

import numpy as np
import torch

from models import load_model, rollout
from models.evaluate import goal_rate
from models.fast import compile_field

SHIPPED_GRASP = Path(__file__).resolve().parents[2] / "skills" / "shipped" / "grasp.rsds"
STARTS = 200
ATTRACTOR_TOL = 0.05  # within one goal radius at the end of the horizon


def fast_rollout(model, x0, dt, steps):
    """Exp-map Euler rollouts of the field the skill server serves (models.fast)."""
    field, m = compile_field(model), model.manifold
    x, out = x0, [x0]
    for _ in range(steps):
        v = torch.from_numpy(field.velocity(x.numpy()))
        x = m.projx(m.expmap(x, dt * v))
        out.append(x)
    return torch.stack(out)


def check_lyapunov(model, x0, steps, roll=rollout):
    m = model.manifold
    dt = 0.5 / goal_rate(model)
    traj = roll(model, x0, dt, steps)  # (S+1, N, n)
    with torch.no_grad():
        flat = traj.reshape(-1, m.ambient_dim)
        y = model.psi(flat).reshape(traj.shape)
        v = m.logmap(model.latent_attractor.expand_as(y), y).norm(dim=-1) ** 2
        speed = model.velocity(traj[:-1].reshape(-1, m.ambient_dim)).norm(dim=-1)
        step = dt * speed.reshape(v[:-1].shape)
    d = m.dist(traj, model.attractor.expand_as(traj))
    outside = d[:-1] > step.clamp_min(1e-8)  # not yet within one step of the attractor
    bad = outside & ~(v[1:] < v[:-1])
    assert not bad.any(), f"V increased at {int(bad.sum())} (step, start) pairs, dt={dt:.3g}"
    return d[-1]


def test_lyapunov_decreases_on_a_trained_lasa_model(trained_gshape):
    g = torch.Generator().manual_seed(11)
    model = trained_gshape
    x0 = model.manifold.random_uniform(STARTS, generator=g, dtype=model.dtype)
    steps = int(np.ceil(2 * np.pi / model.hyper["speed"] * goal_rate(model) / 0.5))
    final = check_lyapunov(model, x0, steps)
    assert final.max() < ATTRACTOR_TOL, f"worst final distance {final.max():.3g}"


POSE_STARTS = 50
POSE_HORIZON = 40.0  # s: generous; the RBF may slow the field to speed * exp(-kappa_max) in places


def test_lyapunov_decreases_on_the_shipped_pose_skill():
    """On the served field (the fast path, which equals the training path: test_fast.py)."""
    model = load_model(SHIPPED_GRASP)
    g = torch.Generator().manual_seed(12)
    x0 = model.manifold.random_uniform(POSE_STARTS, generator=g, dtype=model.dtype,
                                       center=model.attractor, radius=0.3)
    steps = int(np.ceil(POSE_HORIZON * goal_rate(model) / 0.5))
    final = check_lyapunov(model, x0, steps, roll=fast_rollout)
    assert final.max() < ATTRACTOR_TOL, f"worst final distance {final.max():.3g}"


def test_speed_is_bounded_below_away_from_the_goal(trained_gshape):
    """No stall far from the goal (docs/models.md section 4): |xdot| >= speed * exp(-kappa_max) *
    tanh(d(x, x*) / goal_radius) everywhere, whatever psi does to distances."""
    model = trained_gshape
    g = torch.Generator().manual_seed(13)
    x = model.manifold.random_uniform(2000, generator=g, dtype=model.dtype)
    hp = model.hyper
    with torch.no_grad():
        speed = model.velocity(x).norm(dim=-1)
    d = model.manifold.dist(x, model.attractor.expand_as(x))
    floor = hp["speed"] * np.exp(-hp["kappa_max"]) * torch.tanh(d / hp["goal_radius"])
    assert (speed >= floor * (1 - 1e-9)).all(), f"min ratio {(speed / floor).min():.3g}"
