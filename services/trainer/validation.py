"""What a training submission must satisfy, checked in the trainer's query handler.

Every refusal is a ProtocolError(INVALID_ARGUMENT) with one sentence naming the field, the
demonstration and, where it helps, the sample. Accepted demonstrations are returned projected
onto the manifold (points) and its tangent spaces (velocities): inside, they are trusted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from models.field import frechet_mean
from models.manifolds import Manifold, manifold_from_spec
from protocol import ErrorCode, ProtocolError, decode_array
from protocol.keys import check_name

# Recorded data may be float32: a sphere factor within this of unit norm is accepted and projected.
ON_MANIFOLD_ATOL = 1e-3
MAX_DEMOS = 1000
MAX_SAMPLES = 500_000  # over all demonstrations
METHODS = ("rsds", "euclidean_flow", "projected_euclidean_flow")


def _invalid(message: str) -> ProtocolError:
    return ProtocolError(ErrorCode.INVALID_ARGUMENT, message)


# -- settings: a whitelist with ranges --------------------------------------------------------
@dataclass(frozen=True)
class Setting:
    default: Any
    check: Callable[[Any], str | None]  # the reason a value is refused, or None
    help: str


def _int(lo: int, hi: int, optional: bool = False):
    def check(v):
        if optional and v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            return f"must be an integer in [{lo}, {hi}]" + (" or null" if optional else "")
        return None
    return check


def _float(lo: float, hi: float, *, open_low: bool = False):
    def check(v):
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
            and (lo < v if open_low else lo <= v) and v <= hi
        return None if ok else f"must be a number in {'(' if open_low else '['}{lo:g}, {hi:g}]"
    return check


def _choice(choices):
    return lambda v: None if v in choices else f"must be one of {', '.join(choices)}"


def _opt(check):
    return lambda v: None if v is None else check(v)


# Keys a worker passes to models.train under the same name; the others are the trainer's own.
SETTINGS: dict[str, Setting] = {
    "method": Setting("rsds", _choice(METHODS), "model kind"),
    "epochs": Setting(2000, _int(1, 100_000), "training epochs"),
    "lr": Setting(1e-3, _float(0.0, 1.0, open_low=True), "Adam learning rate"),
    "lr_decay_epoch": Setting(1000, _int(0, 1_000_000), "epoch of the x0.1 learning-rate step (0: none)"),
    "width": Setting(None, _int(1, 1024, optional=True), "hidden width (null: 32, or 16 on 6-D manifolds)"),
    "seed": Setting(0, _int(0, 2**31 - 1), "random seed of training and validation"),
    "samples_per_demo": Setting(100, _int(2, 100_000, optional=True),
                                "subsample each demonstration evenly to this many samples (null: all)"),
    "holdout": Setting(0, _int(0, 1), "hold the last demonstration out and report its velocity MSE"),
    "n_centers": Setting(20, _int(0, 4096), "RBF centres of the magnitude"),
    "goal_radius": Setting(None, _opt(_float(0.0, 100.0, open_low=True)),
                           "radius of the smooth stop at the goal (null: 5% of the data extent)"),
    "hidden_layers": Setting(None, _int(1, 16, optional=True), "hidden layers of the flow's MLP"),
    "n_charts": Setting(None, _int(1, 256, optional=True), "charts of the dynamic chart method"),
    "steps_per_chart": Setting(None, _int(1, 4096, optional=True), "Euler steps per chart"),
    "layer_lipschitz": Setting(None, _opt(_float(0.0, 1e6, open_low=True)), "spectral bound of each layer"),
    "kappa_max": Setting(None, _opt(_float(0.0, 50.0, open_low=True)), "bound of the RBF exponent"),
    "goal_tolerance": Setting(None, _opt(_float(0.0, 100.0, open_low=True)),
                              "largest distance of a demonstration's end from the common goal "
                              "(null: 2% of the data extent)"),
    "min_success_rate": Setting(0.9, _float(0.0, 1.0), "validation: fraction of sampled starts that must converge"),
    "n_starts": Setting(1000, _int(1, 100_000), "validation: number of sampled starts"),
    "threads": Setting(1, _int(1, 256), "torch threads of the worker"),
}
# models.train's keyword for each setting it takes (the rest stay in the trainer).
TRAIN_KWARGS = {"method": "method", "epochs": "epochs", "lr": "lr", "lr_decay_epoch": "lr_decay_epoch",
                "width": "width", "seed": "seed", "samples_per_demo": "samples_per_demo",
                "n_centers": "n_centers", "goal_radius": "goal_radius", "hidden_layers": "hidden_layers",
                "n_charts": "n_charts", "steps_per_chart": "steps_per_chart",
                "layer_lipschitz": "layer_lipschitz", "kappa_max": "kappa_max",
                "goal_tolerance": "goal_tol", "threads": "num_threads"}


def check_settings(settings: Any) -> dict:
    """Complete the settings with defaults; refuse unknown keys by name and values out of range."""
    if settings is None:
        settings = {}
    if not isinstance(settings, dict):
        raise _invalid(f"settings must be a map, got {type(settings).__name__}")
    unknown = sorted(str(k) for k in settings if k not in SETTINGS)
    if unknown:
        raise _invalid(f"unknown setting(s) {', '.join(unknown)}; valid settings: {', '.join(sorted(SETTINGS))}")
    out = {}
    for name, spec in SETTINGS.items():
        value = settings.get(name, spec.default)
        reason = spec.check(value)
        if reason is not None:
            raise _invalid(f"setting {name} {reason}, got {value!r}")
        out[name] = float(value) if isinstance(value, float) or (isinstance(spec.default, float) and value is not None) else value
    return out


# -- skill and manifold -----------------------------------------------------------------------
def check_skill(name: Any) -> str:
    try:
        return check_name("skill", name)
    except ValueError as exc:
        raise _invalid(str(exc)) from None


def check_manifold(spec: Any) -> Manifold:
    try:
        return manifold_from_spec(spec)
    except (ValueError, TypeError) as exc:
        raise _invalid(f"manifold: {exc}") from None


# -- demonstrations ---------------------------------------------------------------------------
def decode_demos(raw: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """The wire form ``[{positions: array, velocities: array}, ...]`` as numpy pairs."""
    if not isinstance(raw, list):
        raise ProtocolError(ErrorCode.MALFORMED, "demos must be a list of {positions, velocities} maps")
    demos = []
    for i, d in enumerate(raw):
        if not isinstance(d, dict) or "positions" not in d or "velocities" not in d:
            raise ProtocolError(ErrorCode.MALFORMED, f"demonstration {i} must be a map with positions and velocities")
        demos.append((decode_array(d["positions"], f"demos[{i}].positions"),
                      decode_array(d["velocities"], f"demos[{i}].velocities")))
    return demos


def check_demos(demos: list, manifold: Manifold, goal_tolerance: float | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Refuse demonstrations unfit for training; return them as float64, projected."""
    if not demos:
        raise _invalid("no demonstrations: send at least one")
    if len(demos) > MAX_DEMOS:
        raise _invalid(f"{len(demos)} demonstrations exceed the limit of {MAX_DEMOS}")
    n = manifold.ambient_dim
    total = 0
    out = []
    for i, (x, v) in enumerate(demos):
        x, v = np.asarray(x), np.asarray(v)
        for what, a in (("positions", x), ("velocities", v)):
            if a.dtype.kind != "f":
                raise _invalid(f"demonstration {i}: {what} must be float32 or float64, got {a.dtype}")
            if a.ndim != 2:
                raise _invalid(f"demonstration {i}: {what} must have shape (T, {n}), got {list(a.shape)}")
        if x.shape[0] == 0:
            raise _invalid(f"demonstration {i} is empty")
        if x.shape[1] != n:
            raise _invalid(f"demonstration {i} has {x.shape[1]} coordinates per sample; "
                           f"{manifold} needs {n} (wrong dimension)")
        if v.shape != x.shape:
            raise _invalid(f"demonstration {i}: velocities of shape {list(v.shape)} do not match "
                           f"positions of shape {list(x.shape)}")
        if x.shape[0] < 2:
            raise _invalid(f"demonstration {i} has a single sample; at least 2 are needed")
        for what, a in (("positions", x), ("velocities", v)):
            bad = ~np.isfinite(a).all(axis=1)
            if bad.any():
                raise _invalid(f"demonstration {i}: {what} contain NaN or Inf (sample {int(np.flatnonzero(bad)[0])})")
        total += x.shape[0]
        if total > MAX_SAMPLES:
            raise _invalid(f"more than {MAX_SAMPLES} samples in all; subsample the demonstrations")
        xt = torch.from_numpy(np.array(x, dtype=np.float64))
        reason = manifold.check_point(xt, atol=ON_MANIFOLD_ATOL)
        if reason:
            raise _invalid(f"demonstration {i} is off the manifold {manifold}: {reason}")
        xt = manifold.projx(xt)
        vt = manifold.proju(xt, torch.from_numpy(np.array(v, dtype=np.float64)))
        out.append((xt.numpy(), vt.numpy()))
    _check_goals(out, manifold, goal_tolerance)
    return out


def _check_goals(demos, manifold: Manifold, tolerance: float | None) -> None:
    """All demonstrations must end at one goal: each end within ``tolerance`` of their Karcher
    mean (default: 2% of the data's extent, as models.train checks it)."""
    ends = torch.from_numpy(np.stack([x[-1] for x, _ in demos]))
    goal = frechet_mean(manifold, ends, ends[0])
    dist = manifold.dist(ends, goal.expand_as(ends))
    if not torch.isfinite(dist).all():
        raise _invalid("inconsistent goals: the demonstrations' ends have no common mean on the manifold")
    if tolerance is None:
        extent = max(float(manifold.dist(torch.from_numpy(x), goal.expand(len(x), -1)).max()) for x, _ in demos)
        tolerance = 0.02 * extent + 1e-9
    worst = int(torch.argmax(dist))
    if float(dist[worst]) > tolerance:
        raise _invalid(
            f"inconsistent goals: demonstration {worst} ends {float(dist[worst]):.3g} from the common goal "
            f"(tolerance {tolerance:.3g}); shift the demonstrations to one target"
        )
