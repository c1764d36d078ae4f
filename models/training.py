"""``train``: demonstrations on a manifold -> a trained RSDS (or baseline) model.

Velocity regression (paper section 4.1): the mean squared ambient-coordinate error of the
velocity over all (subsampled) samples, full batch (or ``batch_size`` random samples an
epoch), Adam (lr 1e-3, x0.1 after 1000 of 2000 epochs by default); optionally joined by a
trajectory loss (``rollout_loss``) or a far-field prior (``far_field``), both off by default.
A loss that stays far above the best so far goes back to the best epoch (``_Rollback``).
Every setting is a field of ``TrainSettings``.
"""

from __future__ import annotations

import copy
import math
import time
from typing import Any, Callable

import torch

from .candidates import best_of
from .demos import common_goal, data_hash, subsample, validate_demos
from .evaluate import torch_threads
from .far_field import far_field_loss, far_field_points
from .field import kmeans
from .flow import check_compiler, compiled_steps
from .manifolds import Manifold
from .rollout_loss import rollout_loss, rollout_windows
from .rsds import build_model
from .settings import DTYPES, TrainSettings

__all__ = ["TrainSettings", "train", "validate_demos", "common_goal", "LIBRARY_VERSION"]

LIBRARY_VERSION = "0.1.0"
# the settings of the terms beside the velocity MSE, recorded in every model's metadata
_LOSS_TERM_SETTINGS = ("rollout_weight", "rollout_horizon", "rollout_start", "far_weight",
                       "far_radius", "far_target", "speed_weight")


# --- training ---------------------------------------------------------------------------------
def train(demos, manifold: Manifold, settings: TrainSettings | None = None, *,
          progress: bool = True, callback: Callable[[int, float], Any] | None = None,
          validation=None, **overrides):
    """Train a model on demonstrations and return it (``model.metadata`` has the record).

    demos: list of (positions (T, n), velocities (T, n)) on ``manifold`` (arrays or tensors),
        all ending at one common goal (the attractor).
    settings: a ``TrainSettings`` (default: all defaults); ``**overrides`` replace its fields,
        so ``train(demos, m, epochs=200)`` works.
    validation: optional held-out demos; their velocity MSE goes to the metadata.
    callback(epoch, loss): called after every epoch; returning False stops training.  With
        ``candidates`` K > 1 the epochs count on through the K trainings (K * epochs in all).
    """
    if settings is None:
        settings = TrainSettings()
    if not isinstance(settings, TrainSettings):
        raise ValueError(f"settings must be a TrainSettings, got {type(settings).__name__} "
                         f"(TrainSettings.from_dict turns a map into one)")
    settings = settings.replace(**overrides) if overrides else settings
    if not isinstance(manifold, Manifold):
        raise ValueError(f"manifold must be a models.manifolds.Manifold, got {manifold!r}")
    if settings.compile_steps:
        check_compiler()
    with torch_threads(settings.num_threads):
        if settings.candidates == 1:
            return _train(demos, manifold, settings, progress, callback, validation)
        t_start = time.time()
        seen = subsample(validate_demos(demos, manifold), settings.samples_per_demo)
        model = best_of(lambda s, relay: _train(demos, manifold, s, progress, relay, validation),
                        seen, settings, callback)
        model.metadata["train_time_s"] = round(time.time() - t_start, 3)
        return model


def _train(demos, manifold: Manifold, s: TrainSettings, progress, callback, validation):
    t_start = time.time()
    demos = validate_demos(demos, manifold)
    goal, extent = common_goal(manifold, demos, s.goal_tol)
    digest = data_hash(demos)
    demos = subsample(demos, s.samples_per_demo)
    dtype = DTYPES[s.dtype]
    xs = torch.cat([x for x, _ in demos]).to(dtype)
    vs = torch.cat([v for _, v in demos]).to(dtype)
    g = torch.Generator().manual_seed(s.seed)  # k-means first, then the invertibility probe
    model = _initial_model(manifold, goal.to(dtype), extent, xs, vs, s, g)
    windows = None
    if s.rollout_weight > 0:
        windows = rollout_windows(manifold, [(x.to(dtype), v.to(dtype)) for x, v in demos],
                                  s.rollout_horizon, _stride(s.rollout_horizon))
    far = None
    if s.far_weight > 0:
        radius = s.far_radius if s.far_radius is not None else 0.05 * extent
        far = far_field_points(manifold, xs, model.attractor.detach(), n=_FAR_POINTS,
                               radius=radius, goal_radius=model.hyper["goal_radius"],
                               generator=g, vs=vs, target=s.far_target)
    with compiled_steps(s.compile_steps):
        history, stopped, parts, rollbacks = _fit(model, xs, vs, windows, far, s, progress,
                                                  callback)
    model.eval()
    meta = _metadata(s, manifold, len(demos), int(xs.shape[0]), digest, history, stopped, parts,
                     rollbacks, t_start)
    with torch.no_grad():
        if validation is not None:
            val = validate_demos(validation, manifold)
            vx = torch.cat([x for x, _ in val]).to(dtype)
            vv = torch.cat([v for _, v in val]).to(dtype)
            meta["validation_velocity_mse"] = float(((model.velocity(vx) - vv) ** 2).mean())
        if s.check_invertibility and model.eta is not None:
            meta["max_step_lipschitz"] = _check_invertible(model, xs, extent, g)
    model.metadata = meta
    return model


def _metadata(s: TrainSettings, manifold, n_demos: int, n_samples: int, digest: str,
              history: list[float], stopped: bool, parts: dict, rollbacks: list[int],
              t_start: float) -> dict[str, Any]:
    """The training record of ``model.metadata`` (docs/models.md section 5 lists it)."""
    return {
        "method": s.method,
        # "version" is the skill version, set by the model store
        "library_version": LIBRARY_VERSION,
        "manifold": str(manifold),
        "epochs": s.epochs,
        "epochs_run": len(history),
        "stopped_early": stopped,
        "lr": s.lr,
        "lr_decay_epoch": s.lr_decay_epoch,
        "lr_schedule": s.lr_schedule,
        "seed": s.seed,
        "candidates": s.candidates,
        "dtype": s.dtype,
        "compile_steps": s.compile_steps,
        "n_demos": n_demos,
        "n_train_samples": n_samples,
        "batch_size": s.batch_size,
        "data_sha256": digest,
        "loss_history": history,
        "final_loss": history[-1] if history else None,
        "rollback_factor": s.rollback_factor,
        "rollback_patience": s.rollback_patience,
        "rollback_epochs": rollbacks,
        **{name: getattr(s, name) for name in _LOSS_TERM_SETTINGS},
        **parts,
        "train_time_s": round(time.time() - t_start, 3),
        "created_unix": round(time.time(), 3),
    }


def _initial_model(manifold, goal, extent, xs, vs, s: TrainSettings, g: torch.Generator):
    """The untrained model: hyper-parameters completed from the data, RBF centres by k-means
    (on the manifold for RSDS, in R^n for the baselines)."""
    speeds = vs.norm(dim=-1)
    moving = speeds[speeds > 1e-9 * max(speeds.max().item(), 1e-300)]
    if len(moving) == 0:
        raise ValueError("all demonstrated velocities are zero")
    hp = {name: getattr(s, name) for name in ("hidden_layers", "n_charts", "steps_per_chart",
                                              "solver", "layer_lipschitz", "kappa_max")}
    hp["speed"] = s.speed if s.speed is not None else float(moving.median())
    hp["width"] = s.width if s.width is not None else (16 if manifold.dim >= 6 else 32)
    hp["goal_radius"] = s.goal_radius if s.goal_radius is not None else 0.05 * extent
    hp["flow_scale"] = s.flow_scale if s.flow_scale is not None else 0.5 * extent
    hp["n_centers"] = min(s.n_centers, xs.shape[0])
    model = build_model(s.method, manifold, goal, hp, dtype=xs.dtype, seed=s.seed)
    if hp["n_centers"]:
        centers, spread = kmeans(model.magnitude.manifold, xs.to(torch.float64), hp["n_centers"],
                                 generator=g)
        with torch.no_grad():
            model.magnitude.centers.copy_(centers.to(xs.dtype))
            model.magnitude.log_sigma.copy_(
                torch.log(spread.clamp_min(1e-3 * extent)).to(xs.dtype))
    return model


# Exp-Euler steps per demonstrated interval in the trajectory loss.  With the demonstrated
# velocities one step of an interval lands exactly on the next sample (v dt = Log), so one is
# consistent with the velocity MSE; 2 cost twice the time and fitted worse (docs/models.md §10).
ROLLOUT_SUBSTEPS = 1


def _stride(horizon: int) -> int:
    # windows side by side: every sample is in one window, at the least cost
    return horizon


# points of the far-field prior; their velocity pass costs as much as the data's (an epoch's cost
# is its count of sequential small ops, not its batch): it doubles an epoch (docs/models.md §5)
_FAR_POINTS = 256


def _objective(model, xs, vs, windows, far, s: TrainSettings, rollout_weight: float):
    """The training loss: velocity MSE (+ speed_weight * speed loss, + rollout_weight *
    trajectory loss, + far_weight * far-field prior), and its parts."""
    v = model.velocity(xs)
    velocity = ((v - vs) ** 2).mean()
    loss, parts = velocity, {"velocity_loss_final": velocity.item()}
    if s.speed_weight > 0:
        speed = _speed_loss(v, vs)
        loss, parts["speed_loss_final"] = loss + s.speed_weight * speed, speed.item()
    if windows is not None and rollout_weight > 0:
        trajectory = rollout_loss(model, windows, ROLLOUT_SUBSTEPS)
        loss, parts["rollout_loss_final"] = loss + rollout_weight * trajectory, trajectory.item()
    if far is not None:
        prior = far_field_loss(model, far, model.hyper["speed"])
        loss, parts["far_loss_final"] = loss + s.far_weight * prior, prior.item()
    return loss, parts


def _speed_loss(v: torch.Tensor, vs: torch.Tensor) -> torch.Tensor:
    """mean (|v| - |v_demo|)^2, ambient norms as the velocity MSE's.  The velocity MSE alone is
    minimised over the speed at |v_demo| cos(angle between the two): where the direction is
    not fitted yet (a W's turns at a short training), the magnitude learns to crawl, and the
    reproduction falls behind the demonstration (docs/models.md §10).  The speed does not
    depend on the direction, so this term pulls the magnitude to the demonstrated speed
    whatever the direction does.  (|v| with a floor under the root: v is 0 at the goal.)"""
    speed = (v.pow(2).sum(-1) + torch.finfo(v.dtype).tiny).sqrt()
    return ((speed - vs.norm(dim=-1)) ** 2).mean()


def _fit(model, xs, vs, windows, far, s: TrainSettings, progress: bool, callback):
    """Adam on the velocity MSE, full batch or ``batch_size`` samples an epoch, joined after
    ``rollout_start`` of the epochs by the trajectory loss (``windows``) and from the start by
    the far-field prior (``far``; either None: off): (loss history, stopped early by the
    callback, the last epoch's loss parts, the epochs rolled back)."""
    first_rollout = int(s.rollout_start * s.epochs)
    batch_rng = _batch_rng(xs.shape[0], s)
    parts: dict = {}
    opt = torch.optim.Adam(model.parameters(), lr=s.lr)
    sched = _scheduler(opt, s)
    guard = _Rollback(model, opt, s.rollback_factor, s.rollback_patience) \
        if s.rollback_factor else None
    history: list[float] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=s.epochs, desc=f"train {s.method} on {model.manifold}", leave=False)
    try:
        for epoch in range(s.epochs):
            opt.zero_grad(set_to_none=True)
            weight = s.rollout_weight if epoch >= first_rollout else 0.0
            if guard is not None and weight and epoch == first_rollout:
                guard.objective_changed()
            bx, bv = xs, vs
            if batch_rng is not None:  # this epoch's mini-batch: a random permutation's first rows
                rows = torch.randperm(xs.shape[0], generator=batch_rng)[:s.batch_size]
                bx, bv = xs[rows], vs[rows]
            loss, parts = _objective(model, bx, bv, windows, far, s, weight)
            value = loss.item()
            if guard is None or not guard.rolled_back(epoch, value):
                if not math.isfinite(value):
                    raise RuntimeError(f"training diverged at epoch {epoch} (loss {value})")
                loss.backward()
                opt.step()
            if sched is not None:
                sched.step()
            history.append(value)
            if bar is not None:
                bar.update(1)
                if epoch % 10 == 0:
                    bar.set_postfix(loss=f"{value:.3g}")
            if callback is not None and callback(epoch, value) is False:
                return history, True, parts, _epochs(guard)
    finally:
        if bar is not None:
            bar.close()
    return history, False, parts, _epochs(guard)


class _Rollback:
    """Back to the best epoch when the loss leaves it for good: where an epoch's full-batch
    loss has been above ``factor`` times the best so far for ``patience`` epochs in a row (or
    is not finite), the weights and Adam's state of the best epoch are restored and the
    learning rate halved, and that epoch takes no step.

    Why: at the study's lr 1e-2, Adam now and then leaves a good basin and does not come back:
    of the 180 R-LASA S^3 models, three ended at 2-9x their shape's usual loss (docs/models.md
    section 10, point 9).  Jumps that come back within a few epochs are common (a jump of 3x
    or more in 13 of those 180 models), and rolling them back as well changed the held-out
    error at random, often for the worse: hence the patience.  A run whose loss never stays
    up is not touched: its weights are bit for bit those it would have without this."""

    def __init__(self, model, opt, factor: float, patience: int):
        self.model, self.opt, self.factor, self.patience = model, opt, factor, patience
        self.best = math.inf
        self.saved = None
        self.above = 0  # epochs in a row above factor x best
        self.epochs: list[int] = []

    def objective_changed(self) -> None:
        """The loss changes meaning (the trajectory loss joins): compare with this one on."""
        self.best = math.inf
        self.above = 0

    def rolled_back(self, epoch: int, value: float) -> bool:
        """Check an epoch's loss (of the current weights, before its step): True where the
        best epoch was restored (the caller then takes no step)."""
        if value < self.best:
            self.best = value
            self.above = 0
            self.saved = (copy.deepcopy(self.model.state_dict()),
                          copy.deepcopy(self.opt.state_dict()))
            return False
        finite = math.isfinite(value)
        self.above = self.above + 1 if not finite or value > self.factor * self.best else 0
        if self.saved is None or (finite and self.above < self.patience):
            return False
        lrs = [group["lr"] * 0.5 for group in self.opt.param_groups]
        self.model.load_state_dict(self.saved[0])
        # a copy: Adam updates its moments in place, and the saved ones may be needed again
        self.opt.load_state_dict(copy.deepcopy(self.saved[1]))
        for group, lr in zip(self.opt.param_groups, lrs, strict=True):
            group["lr"] = lr
        self.above = 0
        self.epochs.append(epoch)
        return True


def _batch_rng(n: int, s: TrainSettings) -> torch.Generator | None:
    """The generator of the epochs' mini-batch rows (None: full batch), seeded by the seed and
    of its own, so that the k-means and the invertibility probe draw what they draw without
    it; a fixed batch size keeps the compiled chart steps' shapes static.  Why mini-batches:
    an epoch's cost is mostly its count of small ops, so half the samples cost about 0.7x of
    all of them, but a fit on every 20th sample of a demonstration can generalise worse than
    on every 10th (GShape: held-out DTWD 0.10 against 0.066 at the paper's settings).  A
    random 303 of every 5th sample an epoch costs the sparser epoch and sees them all (GShape
    0.055 at 400 epochs); shapes that want a slow full-batch descent (Sshape, Sharpc, Spoon)
    lose by the noise, so it is off by default (docs/results.md "A fresh paper reference")."""
    if s.batch_size is None or s.batch_size >= n:
        return None
    return torch.Generator().manual_seed(s.seed + 0x5EED)


def _epochs(guard: _Rollback | None) -> list[int]:
    return [] if guard is None else list(guard.epochs)


def _scheduler(opt, s: TrainSettings):
    if s.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(s.epochs - 1, 1),
                                                          eta_min=s.lr * s.lr_decay)
    return torch.optim.lr_scheduler.StepLR(opt, step_size=s.lr_decay_epoch, gamma=s.lr_decay) \
        if s.lr_decay_epoch else None


def _check_invertible(model, xs, extent: float, g: torch.Generator) -> float:
    """max h Lip of a chart step on the training points and 256 uniform samples; RuntimeError
    if a step is not invertible there."""
    probe = torch.cat([xs, model.manifold.random_uniform(
        256, generator=g, dtype=xs.dtype, center=model.attractor, radius=extent)])
    lip = float(model.max_step_lipschitz(probe).max())
    if not lip < 1.0:
        raise RuntimeError(
            f"a chart step of the trained diffeomorphism is not invertible "
            f"(h*Lip = {lip:.3g} >= 1); retrain with a smaller layer_lipschitz "
            f"or more steps_per_chart")
    return lip
