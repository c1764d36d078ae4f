"""Rollouts and the success-rate metric (docs/metrics.md, docs/models.md section 6).

Success rate: ``n_starts`` initial states drawn uniformly on the manifold (Euclidean factors:
uniform in the cube attractor +- ``radius``) with a fixed seed, integrated by Exp-map Euler
steps ``x <- Exp_x(dt * xdot(x))`` for ``steps`` steps; a start succeeds if its geodesic
distance to the attractor is below ``tol`` at the end.

Why a fixed horizon means something: away from the goal the speed is bounded below,
|xdot| >= speed * exp(-kappa_max) * tanh(r / goal_radius) (the RBF's kappa is bounded), so a
trajectory cannot stall; the default horizon T is ``horizon_lengths`` (4) times the time the
far-field speed needs for half a great circle (pi), and the tolerance is twice the goal radius
(inside it the speed drops smoothly to 0).

Why the default step depends on the model: near the attractor the field is linear,
xdot ~ -(k(x*) / goal_radius) |J d| d / |d| (d = x - x*, J = D psi(x*)), so Euler is monotone
for dt <= 1 / lam and oscillates into a 2-cycle for dt > 2 / lam, with
lam = k(x*) |J|_2 / goal_radius (``goal_rate``).  The default dt is min(T / 400, 1 / lam).
A fixed dt that is too large for a trained model's goal region makes a converging model
"fail" by chattering around the goal at ~ dt * k(x*).
"""

from __future__ import annotations

import contextlib
import math

import torch


@contextlib.contextmanager
def torch_threads(n: int | None):
    """Temporarily use n intra-op threads.  The models are small: one thread is faster than
    several on a loaded machine (measured 0.19 s against 1.7 s per 1000 velocities)."""
    old = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def rollout(model, x0, dt: float, steps: int, num_threads: int | None = 1, *,
            velocity=None, keep_path: bool = True) -> torch.Tensor:
    """Exp-map Euler rollouts: x0 (N, n) -> (steps + 1, N, n), or only the final states (N, n)
    without ``keep_path``.

    The Exp is that of ``model.rollout_manifold`` (plain addition for the unprojected
    EuclideanFlow, which is why it leaves a sphere).  ``velocity``: the field stepped along,
    ``model.velocity`` by default (``models.reproduction.rollout`` passes the compiled one)."""
    m = model.rollout_manifold
    velocity = model.velocity if velocity is None else velocity
    x = torch.as_tensor(x0).to(model.dtype)
    out = [x]
    with torch.no_grad(), torch_threads(num_threads):
        for _ in range(steps):
            x = m.projx(m.expmap(x, dt * velocity(x)))
            if keep_path:
                out.append(x)
    return torch.stack(out) if keep_path else x


def goal_rate(model) -> float:
    """lam = k(x*) / goal_radius: the linearised rate at the attractor, v ~ -lam (x - x*)
    (the goal factor is tanh(d(x, x*) / goal_radius) and the pulled-back direction there is
    -(x - x*) / |x - x*|, whatever D psi)."""
    with torch.no_grad():
        k = model.magnitude(model.attractor.unsqueeze(0))[0].item()
    return k / model.hyper["goal_radius"]


def default_schedule(model, horizon_lengths: float = 4.0, min_steps: int = 400):
    """(dt, steps, tol) used by ``success_rate`` when not given (see the module docstring)."""
    hp = model.hyper
    horizon = horizon_lengths * math.pi / hp["speed"]
    dt = min(horizon / min_steps, 1.0 / goal_rate(model))
    return dt, int(math.ceil(horizon / dt)), 2.0 * hp["goal_radius"]


def success_rate(model, n_starts: int = 1000, seed: int = 0, dt: float | None = None,
                 steps: int | None = None, tol: float | None = None, radius: float = 1.0,
                 return_final: bool = False, num_threads: int | None = 1):
    """Fraction of uniform starts within ``tol`` of the attractor after ``steps`` Euler steps.

    With return_final=True returns (rate, starts (N, n), final distances (N,))."""
    d_dt, d_steps, d_tol = default_schedule(model)
    dt = d_dt if dt is None else dt
    steps = d_steps if steps is None else steps
    tol = d_tol if tol is None else tol
    g = torch.Generator().manual_seed(seed)
    x0 = model.manifold.random_uniform(n_starts, generator=g, dtype=model.dtype,
                                       center=model.attractor, radius=radius)
    m = model.rollout_manifold
    x = x0
    with torch.no_grad(), torch_threads(num_threads):
        for _ in range(steps):
            x = m.projx(m.expmap(x, dt * model.velocity(x)))
        ok = converged(model, x, tol)
        d = model.manifold.dist(model.manifold.projx(x), model.attractor.expand_as(x))
    rate = ok.double().mean().item()
    return (rate, x0, d) if return_final else rate


def converged(model, x: torch.Tensor, tol: float) -> torch.Tensor:
    """(N,) bool: the states x (N, n) that are within ``tol`` of the attractor on the manifold,
    finite, and no further than ``tol`` off it (a state off the manifold, as an unprojected
    EuclideanFlow's, has not reached the attractor on it).  The success criterion."""
    m = model.manifold
    on = m.projx(x)
    d = m.dist(on, model.attractor.expand_as(on))
    off = (x - on).norm(dim=-1) > tol
    return (d < tol) & ~off & torch.isfinite(x).all(-1)
