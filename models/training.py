"""``train``: demonstrations on a manifold -> a trained RSDS (or baseline) model.

Velocity regression (paper section 4.1): minimise the mean squared ambient-coordinate error
between the model's velocity and the demonstrated one over all (subsampled) samples, full
batch, Adam (lr 1e-3, x0.1 after 1000 epochs, 2000 epochs by default).
"""

from __future__ import annotations

import hashlib
import math
import time
from typing import Any, Callable, Sequence

import numpy as np
import torch

from .field import frechet_mean, kmeans
from .manifolds import Manifold
from .rsds import RSDS, EuclideanFlow

METHODS = {
    "rsds": lambda m, a, hp, dtype, seed: RSDS(m, a, hp, dtype=dtype, seed=seed),
    "euclidean_flow": lambda m, a, hp, dtype, seed: EuclideanFlow(m, a, hp, dtype=dtype,
                                                                  seed=seed),
    "projected_euclidean_flow": lambda m, a, hp, dtype, seed: EuclideanFlow(
        m, a, hp, projected=True, dtype=dtype, seed=seed),
}
LIBRARY_VERSION = "0.1.0"


def _as_array(a: Any, what: str, dtype) -> torch.Tensor:
    try:
        t = torch.as_tensor(np.asarray(a.detach().cpu() if isinstance(a, torch.Tensor) else a,
                                       dtype=np.float64))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not a numeric array ({exc})") from None
    return t.to(dtype)


def validate_demos(demos: Any, manifold: Manifold, dtype=torch.float64, atol: float = 1e-4):
    """[(positions (T, n), velocities (T, n))] -> list of projected tensor pairs, or ValueError."""
    if isinstance(demos, (str, bytes)) or not isinstance(demos, Sequence) or len(demos) == 0:
        raise ValueError("demos must be a non-empty list of (positions, velocities) pairs")
    n = manifold.ambient_dim
    out = []
    for i, demo in enumerate(demos):
        if not isinstance(demo, (tuple, list)) or len(demo) != 2:
            raise ValueError(f"demo {i}: expected a (positions, velocities) pair")
        x = _as_array(demo[0], f"demo {i} positions", dtype)
        v = _as_array(demo[1], f"demo {i} velocities", dtype)
        for name, a in (("positions", x), ("velocities", v)):
            if a.ndim != 2 or a.shape[1] != n:
                raise ValueError(f"demo {i} {name}: expected shape (T, {n}) for {manifold}, "
                                 f"got {tuple(a.shape)}")
            if not torch.isfinite(a).all():
                raise ValueError(f"demo {i} {name}: NaN or infinite values")
        if x.shape[0] != v.shape[0]:
            raise ValueError(f"demo {i}: {x.shape[0]} positions but {v.shape[0]} velocities")
        if x.shape[0] < 2:
            raise ValueError(f"demo {i}: a single sample is not a demonstration (need >= 2)")
        reason = manifold.check_point(x, atol=atol)
        if reason:
            raise ValueError(f"demo {i} positions are off {manifold}: {reason}")
        x = manifold.projx(x)
        reason = manifold.check_tangent(x, v, atol=atol)
        if reason:
            raise ValueError(f"demo {i} velocities are not tangent to {manifold}: {reason}")
        out.append((x, manifold.proju(x, v)))
    return out


def _attractor(manifold: Manifold, demos, goal_tol: float | None):
    ends = torch.stack([x[-1] for x, _ in demos])
    goal = frechet_mean(manifold, ends, ends[0])
    spread = manifold.dist(ends, goal.expand_as(ends))
    extent = max(manifold.dist(x, goal.expand_as(x)).max().item() for x, _ in demos)
    tol = goal_tol if goal_tol is not None else 0.02 * extent + 1e-9
    worst = int(spread.argmax())
    if spread[worst] > tol:
        raise ValueError(f"inconsistent goals: demo {worst} ends {spread[worst].item():.3g} "
                         f"from the common goal (tolerance {tol:.3g}); shift the demonstrations "
                         f"to a common target first")
    return goal, extent


def _data_hash(demos) -> str:
    h = hashlib.sha256()
    for x, v in demos:
        h.update(x.to(torch.float64).numpy().tobytes())
        h.update(v.to(torch.float64).numpy().tobytes())
    return h.hexdigest()


def train(demos, manifold: Manifold, *, method: str = "rsds", epochs: int = 2000,
          lr: float = 1e-3, lr_decay_epoch: int = 1000, lr_decay: float = 0.1,
          width: int | None = None, seed: int = 0, dtype: torch.dtype = torch.float64,
          progress: bool = True, callback: Callable[[int, float], Any] | None = None,
          samples_per_demo: int | None = 100, validation=None, goal_tol: float | None = None,
          goal_radius: float | None = None, n_centers: int = 20, num_threads: int | None = 1,
          check_invertibility: bool = True, **hyper):
    """Train a model on demonstrations and return it (``model.metadata`` has the record).

    demos: list of (positions (T, n), velocities (T, n)) on ``manifold`` (arrays or tensors),
        all ending at one common goal (the attractor).
    method: "rsds" | "euclidean_flow" | "projected_euclidean_flow".
    width: MLP width (default 32, or 16 on manifolds of dimension >= 6 as in the paper).
    samples_per_demo: subsample each demo evenly to at most this many samples (None: all).
    validation: optional held-out demos; their velocity MSE goes to the metadata.
    callback(epoch, loss): called after every epoch; returning False stops training.
    goal_radius: radius of the smooth stop at the goal (default 5% of the data extent).
    **hyper: other model hyper-parameters (``models.rsds.HYPER_SCHEMA``): hidden_layers,
        n_charts, steps_per_chart, solver, layer_lipschitz, kappa_max.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid methods: {sorted(METHODS)}")
    if not isinstance(manifold, Manifold):
        raise ValueError(f"manifold must be a models.manifolds.Manifold, got {manifold!r}")
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    for name, value in (("epochs", epochs), ("lr_decay_epoch", lr_decay_epoch)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be a positive number, got {lr!r}")
    unknown = set(hyper) - {"hidden_layers", "n_charts", "steps_per_chart", "solver",
                            "layer_lipschitz", "kappa_max", "speed"}
    if unknown:
        raise ValueError(f"unknown training settings {sorted(unknown)}")

    old_threads = torch.get_num_threads()
    if num_threads:
        torch.set_num_threads(num_threads)
    try:
        return _train(demos, manifold, method, epochs, lr, lr_decay_epoch, lr_decay, width, seed,
                      dtype, progress, callback, samples_per_demo, validation, goal_tol,
                      goal_radius, n_centers, check_invertibility, hyper)
    finally:
        torch.set_num_threads(old_threads)


def _train(demos, manifold, method, epochs, lr, lr_decay_epoch, lr_decay, width, seed, dtype,
           progress, callback, samples_per_demo, validation, goal_tol, goal_radius, n_centers,
           check_invertibility, hyper):
    t_start = time.time()
    demos = validate_demos(demos, manifold, torch.float64)
    goal, extent = _attractor(manifold, demos, goal_tol)
    data_hash = _data_hash(demos)
    if samples_per_demo:
        picked = []
        for x, v in demos:
            idx = torch.linspace(0, x.shape[0] - 1, min(samples_per_demo, x.shape[0])).round()
            idx = idx.long().unique()
            picked.append((x[idx], v[idx]))
        demos = picked
    xs = torch.cat([x for x, _ in demos]).to(dtype)
    vs = torch.cat([v for _, v in demos]).to(dtype)
    speeds = vs.norm(dim=-1)
    moving = speeds[speeds > 1e-9 * max(speeds.max().item(), 1e-300)]
    if len(moving) == 0:
        raise ValueError("all demonstrated velocities are zero")
    hp = dict(hyper)
    hp.setdefault("speed", float(moving.median()))
    hp["width"] = width if width is not None else (16 if manifold.dim >= 6 else 32)
    hp["goal_radius"] = float(goal_radius) if goal_radius is not None else 0.05 * extent
    hp["n_centers"] = min(n_centers, xs.shape[0])
    model = METHODS[method](manifold, goal.to(dtype), hp, dtype, seed)

    # RBF centres: k-means (on the manifold for RSDS, in R^n for the baselines).
    g = torch.Generator().manual_seed(seed)
    if hp["n_centers"]:
        centers, spread = kmeans(model.magnitude.manifold, xs.to(torch.float64), hp["n_centers"],
                                 generator=g)
        with torch.no_grad():
            model.magnitude.centers.copy_(centers.to(dtype))
            model.magnitude.log_sigma.copy_(torch.log(spread.clamp_min(1e-3 * extent)).to(dtype))

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=max(lr_decay_epoch, 1), gamma=lr_decay)
    history: list[float] = []
    stopped = False
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=epochs, desc=f"train {method} on {manifold}", leave=False)
    try:
        for epoch in range(epochs):
            opt.zero_grad(set_to_none=True)
            loss = ((model.velocity(xs) - vs) ** 2).mean()
            if not torch.isfinite(loss):
                raise RuntimeError(f"training diverged at epoch {epoch} (loss {loss.item()})")
            loss.backward()
            opt.step()
            if lr_decay_epoch:
                sched.step()
            value = loss.item()
            history.append(value)
            if bar is not None:
                bar.update(1)
                if epoch % 10 == 0:
                    bar.set_postfix(loss=f"{value:.3g}")
            if callback is not None and callback(epoch, value) is False:
                stopped = True
                break
    finally:
        if bar is not None:
            bar.close()
    model.eval()
    meta: dict[str, Any] = {
        "method": method,
        "library_version": LIBRARY_VERSION,  # "version" is the skill version (set by the model store)
        "manifold": str(manifold),
        "epochs": epochs,
        "epochs_run": len(history),
        "stopped_early": stopped,
        "lr": lr,
        "lr_decay_epoch": lr_decay_epoch,
        "seed": seed,
        "dtype": str(dtype).replace("torch.", ""),
        "n_demos": len(demos),
        "n_train_samples": int(xs.shape[0]),
        "data_sha256": data_hash,
        "loss_history": history,
        "final_loss": history[-1] if history else None,
        "train_time_s": round(time.time() - t_start, 3),
        "created_unix": round(time.time(), 3),
    }
    with torch.no_grad():
        if validation is not None:
            val = validate_demos(validation, manifold, torch.float64)
            vx = torch.cat([x for x, _ in val]).to(dtype)
            vv = torch.cat([v for _, v in val]).to(dtype)
            meta["validation_velocity_mse"] = float(((model.velocity(vx) - vv) ** 2).mean())
        if check_invertibility and model.eta is not None:
            probe = torch.cat([xs, manifold.random_uniform(
                256, generator=g, dtype=dtype, center=model.attractor, radius=extent)])
            lip = float(model.max_step_lipschitz(probe).max())
            meta["max_step_lipschitz"] = lip
            if not lip < 1.0:
                raise RuntimeError(
                    f"a chart step of the trained diffeomorphism is not invertible "
                    f"(h*Lip = {lip:.3g} >= 1); retrain with a smaller layer_lipschitz "
                    f"or more steps_per_chart")
    model.metadata = meta
    return model
