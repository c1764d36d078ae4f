"""What a training submission must satisfy, checked in the trainer's query handler.

The demonstrations, the goal and the training settings are checked by the library's own checks
(``models.validate_demos``, ``models.common_goal``, ``models.TrainSettings``); this module adds
only what is about jobs: the wire form, limits on a job's size, and the settings of the job's
success-rate check. Every refusal is a ProtocolError(INVALID_ARGUMENT) with one sentence naming
the field, the demonstration and, where it helps, the sample. Accepted demonstrations are
returned projected onto the manifold (points) and its tangent spaces (velocities).
Recordings without velocities (times or a rate) are preprocessed first (`with_velocities`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

import models
from models.manifolds import Manifold, manifold_from_spec
from protocol import ErrorCode, ProtocolError, decode_array
from protocol.keys import check_name
from skills.preprocess import preprocess

MAX_DEMOS = 1000
MAX_SAMPLES = 500_000  # over all demonstrations

# The wire's names of two TrainSettings fields (kept: the job schema predates TrainSettings).
WIRE_NAMES = {"goal_tol": "goal_tolerance", "num_threads": "threads"}
_FIELD_OF = {wire: name for name, wire in WIRE_NAMES.items()}
# On the wire, null for these model hyper-parameters has always meant "the default" (for
# layer_lipschitz the library reads None as "no spectral bound", which a job may not ask for).
NULL_IS_DEFAULT = ("hidden_layers", "n_charts", "steps_per_chart", "layer_lipschitz", "kappa_max")


def _int_in(lo: int, hi: int):
    return lambda v: None if isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi \
        else f"must be an integer in [{lo}, {hi}]"


def _fraction(v) -> str | None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
        and 0.0 <= v <= 1.0
    return None if ok else "must be a number in [0, 1]"


# The job's own settings: name -> (default, check giving the reason a value is refused, help).
JOB_SETTINGS = {
    "holdout": (0, _int_in(0, 1), "hold the last demonstration out and report its velocity MSE"),
    "min_success_rate": (0.9, _fraction, "fraction of sampled starts that must converge"),
    "n_starts": (1000, _int_in(1, 100_000), "number of sampled starts of the success-rate check"),
}
# Every setting a submission may carry, by its wire name.
SETTINGS = tuple(WIRE_NAMES.get(f.name, f.name) for f in dataclasses.fields(models.TrainSettings)
                 ) + tuple(JOB_SETTINGS)


class Submission(NamedTuple):
    skill: str
    manifold: Manifold
    demos: list  # [(positions (T, n), velocities (T, n))] float64, projected
    settings: dict  # every setting by its wire name (check_settings)


def _invalid(message: str) -> ProtocolError:
    return ProtocolError(ErrorCode.INVALID_ARGUMENT, message)


def check_submission(msg: dict) -> Submission:
    """A decoded ``<prefix>/train`` request, checked."""
    skill = check_skill(msg["skill"])
    settings = check_settings(msg.get("settings"))
    manifold = check_manifold(msg["manifold"])
    demos = check_demos(with_velocities(decode_demos(msg["demos"]), manifold), manifold,
                        settings["goal_tolerance"])
    return Submission(skill, manifold, demos, settings)


def with_velocities(demos: list, manifold: Manifold) -> list[tuple[np.ndarray, np.ndarray]]:
    """Demonstrations as (positions, velocities): recordings (positions with times, or with
    a rate, no velocities) go through the one preprocessing pipeline, skills/preprocess.py."""
    recorded = [d for d in demos if isinstance(d, Recorded)]
    if not recorded:
        return demos
    if len(recorded) != len(demos):
        raise _invalid("demos: give velocities for every demonstration or for none "
                       "(recordings with times or rate_hz are preprocessed together)")
    try:
        return preprocess([(d.times, d.positions) for d in recorded], manifold.spec())
    except ValueError as exc:
        raise _invalid(str(exc)) from None


class Recorded(NamedTuple):
    """A demonstration without velocities: positions (T, n) at times (T,) s."""

    positions: np.ndarray
    times: np.ndarray


# -- settings ---------------------------------------------------------------------------------
def check_settings(settings: Any) -> dict:
    """Complete the settings with defaults; refuse unknown keys by name and values out of range.
    The result maps every name of ``SETTINGS`` to its value (JSON-able)."""
    if settings is None:
        settings = {}
    if not isinstance(settings, dict):
        raise _invalid(f"settings must be a map, got {type(settings).__name__}")
    unknown = sorted(str(k) for k in settings if k not in SETTINGS)
    if unknown:
        raise _invalid(f"unknown setting(s) {', '.join(unknown)}; "
                       f"valid settings: {', '.join(sorted(SETTINGS))}")
    job = {}
    for name, (default, check, _) in JOB_SETTINGS.items():
        value = settings.get(name, default)
        reason = check(value)
        if reason is not None:
            raise _invalid(f"setting {name} {reason}, got {value!r}")
        job[name] = float(value) if isinstance(default, float) else value
    wanted = {_FIELD_OF.get(k, k): v for k, v in settings.items() if k not in JOB_SETTINGS
              and not (v is None and k in NULL_IS_DEFAULT)}
    try:
        train = models.TrainSettings.from_dict(wanted)
    except ValueError as exc:  # names the field and why
        raise _invalid(_wire_words(str(exc))) from None
    return {**{WIRE_NAMES.get(k, k): v for k, v in train.to_dict().items()}, **job}


def train_settings(settings: dict) -> models.TrainSettings:
    """The TrainSettings of checked settings (what the worker passes to ``models.train``)."""
    return models.TrainSettings.from_dict({_FIELD_OF.get(k, k): v for k, v in settings.items()
                                           if k not in JOB_SETTINGS})


def _wire_words(sentence: str) -> str:
    for name, wire in WIRE_NAMES.items():
        sentence = sentence.replace(f"setting {name} ", f"setting {wire} ")
    return sentence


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
        raise ProtocolError(ErrorCode.MALFORMED,
                            "demos must be a list of {positions, velocities} maps")
    demos = []
    for i, d in enumerate(raw):
        if not isinstance(d, dict) or "positions" not in d or not (
                "velocities" in d or "times" in d or "rate_hz" in d):
            raise ProtocolError(ErrorCode.MALFORMED,
                                f"demonstration {i} must be a map with positions and one of "
                                "velocities, times or rate_hz")
        x = decode_array(d["positions"], f"demos[{i}].positions")
        if "velocities" in d:
            demos.append((x, decode_array(d["velocities"], f"demos[{i}].velocities")))
        elif "times" in d:
            demos.append(Recorded(x, decode_array(d["times"], f"demos[{i}].times")))
        else:
            rate = d["rate_hz"]
            if isinstance(rate, bool) or not isinstance(rate, (int, float)) \
                    or not (math.isfinite(rate) and 0 < rate <= 10_000):
                raise _invalid(f"demos[{i}].rate_hz must be a number in (0, 10000] Hz")
            demos.append(Recorded(x, np.arange(len(x)) / float(rate)))
    return demos


def check_demos(demos: list, manifold: Manifold,
                goal_tolerance: float | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Refuse demonstrations unfit for a job (the library's checks, the wire's float types and
    the size limits); return them as float64, projected."""
    if len(demos) > MAX_DEMOS:
        raise _invalid(f"{len(demos)} demonstrations exceed the limit of {MAX_DEMOS}")
    total = 0
    for i, (x, v) in enumerate(demos):
        for what, a in (("positions", np.asarray(x)), ("velocities", np.asarray(v))):
            if a.dtype.kind != "f":
                raise _invalid(f"demonstration {i}: {what} must be float32 or float64, "
                               f"got {a.dtype}")
        total += len(x) if np.ndim(x) else 0
    if total > MAX_SAMPLES:
        raise _invalid(f"more than {MAX_SAMPLES} samples in all; subsample the demonstrations")
    try:
        # Velocities are kept by their tangent part (docs/trainer.md): a demonstration's
        # finite-difference velocities are not tangent to a sphere to 1e-3.
        checked = models.validate_demos(demos, manifold, project_velocities=True)
        models.common_goal(manifold, checked, goal_tolerance)
    except ValueError as exc:
        raise _invalid(str(exc)) from None
    return [(x.numpy(), v.numpy()) for x, v in checked]
