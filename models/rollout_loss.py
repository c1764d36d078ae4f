"""The trajectory loss: the model rolled out from demonstration points through the real
discrete map, compared with the demonstration (docs/models.md section 5).

Why: the velocity MSE is a one-step objective.  A field whose velocities are close to the
demonstrated ones at the demonstrated points can still let the reproduced path drift off them,
because an error of direction, once the path has left the demonstration, is never seen by the
loss (measured on LASA: docs/models.md "Fidelity").  This loss sees it.

Windows: from every ``stride``-th sample x_t of each demonstration, ``horizon`` samples ahead.
The time between two samples is not given (demonstrations are (position, velocity) pairs); it
is read from them, dt_t = |Log_{x_t}(x_{t+1})| / |v_t|, exact where the velocities are the
Log-map differences of the samples (LASA, R-LASA, the trainer's preprocessing) and the speed
of the demonstration's own step otherwise.  Each interval is integrated by ``substeps``
Exp-map Euler steps of the model, x <- projx(Exp_x(dt/substeps * xdot(x))), the map
``models.rollout`` integrates, so the loss is differentiated through the discrete map itself.

The error after k intervals is divided by the time elapsed, tau_k = dt_t + ... + dt_{t+k-1},
and by the number of ambient coordinates, so the loss is a velocity error, in the units of the
velocity MSE: for one interval and small dt it is the velocity MSE itself
(dist(Exp_x(dt u), Exp_x(dt v)) = dt |u - v| + O(dt^2)), and the two add without a scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .manifolds import Manifold

__all__ = ["RolloutWindows", "rollout_windows", "rollout_loss"]

_TINY_SPEED = 1e-9  # below this fraction of the largest speed a sample counts as at rest


@dataclass(frozen=True)
class RolloutWindows:
    """The windows of the trajectory loss, batched: ``starts`` (B, n), ``targets``
    (horizon, B, n), ``dts`` (horizon, B) in s (0 past a demonstration's end), ``tau``
    (horizon, B) elapsed time, ``mask`` (horizon, B) (True where a target exists)."""

    starts: torch.Tensor
    targets: torch.Tensor
    dts: torch.Tensor
    tau: torch.Tensor
    mask: torch.Tensor


def _intervals(manifold: Manifold, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """dt_t (T - 1,): the time of each step of a demonstration, |Log| / |v| (0 at rest)."""
    step = manifold.logmap(x[:-1], x[1:]).norm(dim=-1)
    speed = v[:-1].norm(dim=-1)
    rest = speed <= _TINY_SPEED * speed.max().clamp_min(1e-300)
    dt = step / torch.where(rest, torch.ones_like(speed), speed)
    # a step taken at rest has no time to read: it gets the median time of the others
    moving = dt[~rest]
    fill = moving.median() if len(moving) else torch.zeros((), dtype=dt.dtype)
    return torch.where(rest, fill.expand_as(dt), dt)


def rollout_windows(manifold: Manifold, demos, horizon: int, stride: int) -> RolloutWindows:
    """The windows of every demonstration ((positions (T, n), velocities (T, n)) pairs on
    ``manifold``), starting at samples 0, stride, 2 stride, ... up to the second last."""
    starts, targets, dts, masks = [], [], [], []
    for x, v in demos:
        t_len = x.shape[0]
        if t_len < 2:
            continue
        dt = torch.cat([_intervals(manifold, x, v), x.new_zeros(horizon)])
        x_pad = torch.cat([x, x[-1:].expand(horizon, -1)])
        begin = torch.arange(0, t_len - 1, stride)
        k = torch.arange(horizon).unsqueeze(-1)  # (horizon, 1)
        starts.append(x[begin])
        targets.append(x_pad[begin + k + 1])      # (horizon, b, n)
        dts.append(dt[begin + k])                 # (horizon, b)
        masks.append(begin + k + 1 <= t_len - 1)
    if not starts:
        raise ValueError("no demonstration has two samples: no window for the trajectory loss")
    dts_all = torch.cat(dts, dim=1)
    mask = torch.cat(masks, dim=1) & (dts_all > 0)
    return RolloutWindows(starts=torch.cat(starts), targets=torch.cat(targets, dim=1),
                          dts=dts_all, tau=dts_all.cumsum(0), mask=mask)


def rollout_loss(model, windows: RolloutWindows, substeps: int = 1) -> torch.Tensor:
    """Mean over windows and steps k of dist(x_hat_k, x_{t+k})^2 / (tau_k^2 n): the model's
    Exp-map Euler rollout (``substeps`` steps per interval, its ``rollout_manifold``'s Exp, as
    ``models.rollout``) against the demonstration, as a velocity error; differentiable in the
    model's parameters."""
    m = model.rollout_manifold
    x = windows.starts
    terms = []
    for k in range(windows.dts.shape[0]):
        h = (windows.dts[k] / substeps).unsqueeze(-1)
        for _ in range(substeps):
            x = m.projx(m.expmap(x, h * model.velocity(x)))
        err = m.dist(x, windows.targets[k]) ** 2
        tau = torch.where(windows.mask[k], windows.tau[k], torch.ones_like(windows.tau[k]))
        terms.append(torch.where(windows.mask[k], err / tau**2, torch.zeros_like(err)))
    total = torch.stack(terms).sum() / windows.mask.sum().clamp_min(1)
    return total / x.shape[-1]
