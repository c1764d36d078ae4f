"""``TrainSettings``: every setting of ``train``, its default, its range and its help, checked
where it is made (the trainer service and the command line build theirs from maps)."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from ._checks import Check, boolean, int_in, number_in, one_of, optional
from .far_field import FAR_TARGETS
from .rsds import HYPER_SCHEMA, MODEL_KINDS, REAL_HYPER

DTYPES = {"float32": torch.float32, "float64": torch.float64}
MAX_SEED = 2**31 - 1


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
    seed: int = _setting(0, int_in(0, MAX_SEED),
                         "random seed of the initial weights, k-means and the checks")
    samples_per_demo: int | None = _setting(
        100, optional(int_in(2, 100_000)),
        "subsample each demonstration evenly to at most this many samples (None: all)")
    batch_size: int | None = _setting(
        None, optional(int_in(1, 10_000_000)),
        "samples in each epoch's Adam step, drawn at random from the (subsampled) samples "
        "every epoch (None, or at least the samples: all of them, full batch)")
    goal_tol: float | None = _setting(
        None, optional(number_in(0, 100.0)),
        "largest distance of a demonstration's end from the common goal "
        "(None: 2% of the data extent)", real=True)
    num_threads: int | None = _setting(1, optional(int_in(1, 256)),
                                       "torch threads while training (None: torch's setting)")
    check_invertibility: bool = _setting(
        True, boolean, "refuse a model with a chart step that is not invertible (h Lip >= 1)")
    candidates: int = _setting(
        1, int_in(1, 32),
        "train this many models from the seeds seed * K ... seed * K + K - 1 and keep the one "
        "whose rollouts reproduce the training demonstrations best (K times the training time)")
    rollback_factor: float | None = _setting(
        3.0, optional(number_in(1.0, 1e6)),
        "a loss that stays above this many times the best so far for rollback_patience "
        "epochs (or one that is not finite) restores the best epoch's weights and optimiser "
        "state and halves the learning rate (None: off)", real=True)
    rollback_patience: int = _setting(
        10, int_in(1, 100_000),
        "epochs in a row above rollback_factor x the best loss before a rollback (a jump "
        "that comes back sooner is left alone)")
    dtype: str = _setting("float64", one_of(DTYPES), "floating-point type of the weights")
    compile_steps: bool = _setting(
        False, boolean, "run each chart step of an epoch as one torch.compile'd graph: the same "
        "model, epochs about half as long, 15-30 s of compiling in a process's first training "
        "(needs g++)")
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
    far_target: str = _setting(
        "goal", one_of(FAR_TARGETS),
        "what the far-field prior asks for: goal, the goal's direction beyond far_radius; "
        "demos, the nearest demonstration sample's direction, within 4 far_radius of the data")
    speed_weight: float = _setting(
        0.0, number_in(0, 1000.0, open_low=False),
        "weight of the speed loss (the field's speed against the demonstrated speed, sample by "
        "sample) beside the velocity MSE; it keeps the magnitude from slowing down where the "
        "direction is still off (0: off)", real=True)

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
