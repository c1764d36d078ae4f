"""``train``: demonstrations on a manifold -> a trained RSDS (or baseline) model.

Velocity regression (paper section 4.1): the mean squared ambient-coordinate error of the
velocity over all (subsampled) samples, full batch, Adam (lr 1e-3, x0.1 after 1000 of 2000
epochs by default); optionally joined by a trajectory loss (``rollout_loss``) or a far-field
prior (``far_field``), both off by default.  Every setting is a field of ``TrainSettings``.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import torch

from ._checks import Check, boolean, int_in, number_in, one_of, optional
from .demos import common_goal, data_hash, subsample, validate_demos
from .evaluate import torch_threads
from .far_field import far_field_loss, far_field_points
from .field import kmeans
from .manifolds import Manifold
from .rollout_loss import rollout_loss, rollout_windows
from .rsds import HYPER_SCHEMA, MODEL_KINDS, REAL_HYPER, build_model

__all__ = ["TrainSettings", "train", "validate_demos", "common_goal", "LIBRARY_VERSION"]

LIBRARY_VERSION = "0.1.0"
_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _setting(default: Any, check: Check, help: str, *, real: bool = False):
    """A TrainSettings field; ``real``: an int given is stored as a float."""
    return dataclasses.field(default=default, metadata={"check": check, "help": help,
                                                        "real": real})


def _hyper(name: str, help: str, *, default: Any = "schema", none_means: str | None = None):
    """A field that is a model hyper-parameter: its range (and default) from HYPER_SCHEMA."""
    schema_default, check = HYPER_SCHEMA[name]
    if none_means is not None:
        check, help = optional(check), f"{help} (None: {none_means})"
    return _setting(schema_default if default == "schema" else default, check, help,
                    real=name in REAL_HYPER)


@dataclasses.dataclass(frozen=True)
class TrainSettings:
    """Every training setting, its default and its range; ValueError names a bad one."""

    method: str = _setting("rsds", one_of(MODEL_KINDS), "model kind: " + ", ".join(MODEL_KINDS))
    epochs: int = _setting(2000, int_in(1, 100_000), "training epochs (full-batch Adam steps)")
    lr: float = _setting(1e-3, number_in(0, 1.0), "Adam learning rate", real=True)
    lr_decay_epoch: int = _setting(1000, int_in(0, 1_000_000),
                                   "epochs between learning-rate steps (0: none)")
    lr_decay: float = _setting(0.1, number_in(0, 1.0), "factor of a learning-rate step",
                               real=True)
    lr_schedule: str = _setting("step", one_of(("step", "cosine")),
                                "step: x lr_decay every lr_decay_epoch; cosine: from lr down to "
                                "lr * lr_decay over the epochs (lr_decay_epoch unused)")
    seed: int = _setting(0, int_in(0, 2**31 - 1),
                         "random seed of the initial weights, k-means and the checks")
    samples_per_demo: int | None = _setting(
        100, optional(int_in(2, 100_000)),
        "subsample each demonstration evenly to at most this many samples (None: all)")
    goal_tol: float | None = _setting(
        None, optional(number_in(0, 100.0)),
        "largest distance of a demonstration's end from the common goal "
        "(None: 2% of the data extent)", real=True)
    num_threads: int | None = _setting(1, optional(int_in(1, 256)),
                                       "torch threads while training (None: torch's setting)")
    check_invertibility: bool = _setting(
        True, boolean, "refuse a model with a chart step that is not invertible (h Lip >= 1)")
    dtype: str = _setting("float64", one_of(_DTYPES), "floating-point type of the weights")
    width: int | None = _hyper("width", "hidden width of the flow's MLP", default=None,
                               none_means="32, or 16 on manifolds of dimension >= 6")
    hidden_layers: int = _hyper("hidden_layers", "hidden tanh layers of the flow's MLP")
    n_charts: int = _hyper("n_charts", "charts of the dynamic chart method")
    steps_per_chart: int = _hyper("steps_per_chart", "solver steps per chart")
    solver: str = _hyper("solver", "chart-step solver")
    layer_lipschitz: float | None = _hyper(
        "layer_lipschitz", "spectral-norm bound of each MLP layer (None: no bound)")
    kappa_max: float = _hyper("kappa_max", "bound of the RBF magnitude's exponent")
    n_centers: int = _hyper("n_centers", "RBF centres of the magnitude (at most the samples)")
    speed: float | None = _hyper("speed", "far-field speed", default=None,
                                 none_means="the median demonstrated speed")
    goal_radius: float | None = _hyper("goal_radius", "radius of the smooth stop at the goal",
                                       default=None, none_means="5% of the data extent")
    flow_scale: float | None = _hyper("flow_scale", "size the flow's MLP sees as one unit",
                                      default=None, none_means="half the data extent")
    rollout_weight: float = _setting(
        0.0, number_in(0, 1000.0, open_low=False),
        "weight of the trajectory loss beside the velocity MSE (0: velocity MSE only)",
        real=True)
    rollout_horizon: int = _setting(
        8, int_in(1, 1000), "samples of a demonstration each trajectory-loss rollout follows")
    rollout_start: float = _setting(
        0.5, number_in(0, 0.99, open_low=False),
        "fraction of the epochs trained on the velocity MSE alone before the trajectory loss "
        "joins", real=True)
    far_weight: float = _setting(
        0.0, number_in(0, 1000.0, open_low=False),
        "weight of the far-field prior (the field heads for the goal away from the "
        "demonstrations) beside the velocity MSE (0: off)", real=True)
    far_radius: float | None = _setting(
        None, optional(number_in(0, 100.0)),
        "distance from the demonstrations beyond which the far-field prior acts, fully at "
        "twice it (None: 5% of the data extent)", real=True)

    def __post_init__(self):
        if isinstance(self.dtype, torch.dtype):  # torch.float64 is accepted for "float64"
            object.__setattr__(self, "dtype", str(self.dtype).replace("torch.", ""))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            reason = f.metadata["check"](value)
            if reason is not None:
                raise ValueError(f"setting {f.name} {reason}, got {value!r}")
            if f.metadata["real"] and value is not None:
                object.__setattr__(self, f.name, float(value))

    @classmethod
    def from_dict(cls, d: Any) -> "TrainSettings":
        """Settings from a map of field names (missing ones take their defaults)."""
        if not isinstance(d, dict):
            raise ValueError(f"training settings must be a map, got {type(d).__name__}")
        _refuse_unknown(d)
        return cls(**d)

    def to_dict(self) -> dict:
        """A JSON-able map of every field."""
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "TrainSettings":
        _refuse_unknown(changes)
        return dataclasses.replace(self, **changes)

    @classmethod
    def fields_help(cls) -> dict[str, str]:
        """{field name: one-line help} (for command-line help and error messages)."""
        return {f.name: f.metadata["help"] for f in dataclasses.fields(cls)}


def _refuse_unknown(d: dict) -> None:
    names = {f.name for f in dataclasses.fields(TrainSettings)}
    unknown = sorted(str(k) for k in d if k not in names)
    if unknown:
        raise ValueError(f"unknown training settings {unknown}; valid: {', '.join(sorted(names))}")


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
    callback(epoch, loss): called after every epoch; returning False stops training.
    """
    if settings is None:
        settings = TrainSettings()
    if not isinstance(settings, TrainSettings):
        raise ValueError(f"settings must be a TrainSettings, got {type(settings).__name__} "
                         f"(TrainSettings.from_dict turns a map into one)")
    settings = settings.replace(**overrides) if overrides else settings
    if not isinstance(manifold, Manifold):
        raise ValueError(f"manifold must be a models.manifolds.Manifold, got {manifold!r}")
    with torch_threads(settings.num_threads):
        return _train(demos, manifold, settings, progress, callback, validation)


def _train(demos, manifold: Manifold, s: TrainSettings, progress, callback, validation):
    t_start = time.time()
    demos = validate_demos(demos, manifold)
    goal, extent = common_goal(manifold, demos, s.goal_tol)
    digest = data_hash(demos)
    demos = subsample(demos, s.samples_per_demo)
    dtype = _DTYPES[s.dtype]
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
                               generator=g)
    history, stopped, parts = _fit(model, xs, vs, windows, far, s, progress, callback)
    model.eval()
    meta: dict[str, Any] = {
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
        "dtype": s.dtype,
        "n_demos": len(demos),
        "n_train_samples": int(xs.shape[0]),
        "data_sha256": digest,
        "loss_history": history,
        "final_loss": history[-1] if history else None,
        "rollout_weight": s.rollout_weight,
        "rollout_horizon": s.rollout_horizon,
        "rollout_start": s.rollout_start,
        "far_weight": s.far_weight,
        "far_radius": s.far_radius,
        **parts,
        "train_time_s": round(time.time() - t_start, 3),
        "created_unix": round(time.time(), 3),
    }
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


def _objective(model, xs, vs, windows, far, rollout_weight: float, far_weight: float):
    """The training loss: velocity MSE (+ rollout_weight * trajectory loss, + far_weight *
    far-field prior), and its parts."""
    velocity = ((model.velocity(xs) - vs) ** 2).mean()
    loss, parts = velocity, {"velocity_loss_final": velocity.item()}
    if windows is not None and rollout_weight > 0:
        trajectory = rollout_loss(model, windows, ROLLOUT_SUBSTEPS)
        loss, parts["rollout_loss_final"] = loss + rollout_weight * trajectory, trajectory.item()
    if far is not None:
        prior = far_field_loss(model, far, model.hyper["speed"])
        loss, parts["far_loss_final"] = loss + far_weight * prior, prior.item()
    return loss, parts


def _fit(model, xs, vs, windows, far, s: TrainSettings, progress: bool, callback):
    """Full-batch Adam on the velocity MSE, joined after ``rollout_start`` of the epochs by
    the trajectory loss (``windows``) and from the start by the far-field prior (``far``;
    either None: off): (loss history, stopped early by the callback, the last epoch's loss
    parts)."""
    first_rollout = int(s.rollout_start * s.epochs)
    parts: dict = {}
    opt = torch.optim.Adam(model.parameters(), lr=s.lr)
    sched = _scheduler(opt, s)
    history: list[float] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=s.epochs, desc=f"train {s.method} on {model.manifold}", leave=False)
    try:
        for epoch in range(s.epochs):
            opt.zero_grad(set_to_none=True)
            weight = s.rollout_weight if epoch >= first_rollout else 0.0
            loss, parts = _objective(model, xs, vs, windows, far, weight, s.far_weight)
            if not torch.isfinite(loss):
                raise RuntimeError(f"training diverged at epoch {epoch} (loss {loss.item()})")
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            value = loss.item()
            history.append(value)
            if bar is not None:
                bar.update(1)
                if epoch % 10 == 0:
                    bar.set_postfix(loss=f"{value:.3g}")
            if callback is not None and callback(epoch, value) is False:
                return history, True, parts
    finally:
        if bar is not None:
            bar.close()
    return history, False, parts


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
