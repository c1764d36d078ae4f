"""R-LASA: the LASA shapes on unit quaternions (S^3) and on 2x2 SPD matrices (issue 14).

The data (CC0, vendored unchanged in ``skills/data/r-lasa/``, attribution and citations in its
README) are Saveriano, Abu-Dakka and Kyrki's (SDS-RM, RAS 2023): 30 shapes x 4
demonstrations x 1000 samples, dt = 0.003 s, every demonstration ending at the goal
(the identity rotation; 100 I).  A shape becomes demonstrations on a manifold:

- ``"uq"``, S^3 (``Sphere(3)``): the file's (w, x, y, z) quaternions reordered to the
  project's (x, y, z, w) and made sign-continuous, anchored at the goal: the last sample on
  the goal's hemisphere, each earlier one on the side of its successor (q and -q are the
  same rotation; a sign flip in the middle would be a jump of the demonstration on S^3);
- ``"spd"``, SPD(2) (``models.manifolds.SPD(2)``, affine-invariant metric): each 2x2
  matrix flattened row-major, the manifold's ambient coordinates.

Velocities come from Log maps between consecutive (kept) samples on the manifold,
``v_t = Log_{x_t}(x_{t+1}) / (t_{t+1} - t_t)``, tangent at x_t, and 0 at the last sample (the
goal), exactly as for LASA on S^2 (``skills/lasa.py``).  Not the files' ``tsVel``: that is
the motion in the one tangent space at the goal (its ``tsPos`` are Log_goal of the samples),
so it is neither tangent at the samples nor the time derivative of the samples on the
manifold away from the goal; the models regress velocities in T_{x_t}.

Files are read with ``scipy.io.loadmat``, a parser of the MATLAB format that never executes
code.  A missing, truncated or unreadable file, arrays of another shape, NaN, non-unit
quaternions or non-symmetric / indefinite matrices raise ValueError naming the file and the
demonstration.

>>> skill = load_rlasa("GShape", "spd")          # doctest: +SKIP
>>> len(skill.train_demos), skill.test_demo[0].shape
(3, (101, 4))
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .demoset import (
    DemoSet,
    check_subsample,
    held_out_last,
    log_velocities,
    on_goal_hemisphere,
    sign_continuous,
    subsample_indices,
)
from .lasa import PAPER_SHAPES

DATA_DIR = Path(__file__).resolve().parent / "data" / "r-lasa"
MANIFOLDS = ("uq", "spd")
DEFAULT_SUBSAMPLE = 10  # every 10th of 1000 samples, as for LASA on S^2
DEFAULT_HELD_OUT = 3  # the last of the 4 demonstrations is the test demonstration
GOAL_ATOL = 1e-6  # largest distance of a demonstration's end from the common goal

# manifold -> (folder, file suffix, struct variable, field with the points)
_LAYOUT = {"uq": ("uq", "_UQ.mat", "demoUQ", "quat"), "spd": ("spd", "_SPD.mat", "demoSPD", "spd")}
_NAME = re.compile(r"^[A-Za-z0-9_]+$")

__all__ = ["load_rlasa", "available_shapes", "rlasa_path", "RLasaSkill", "PAPER_SHAPES",
           "MANIFOLDS", "DATA_DIR"]


def _manifold(manifold: str):
    from models.manifolds import SPD, Sphere  # light: manifolds only, no training code

    return Sphere(3) if manifold == "uq" else SPD(2)


def _check_manifold(manifold) -> None:
    if manifold not in MANIFOLDS:
        raise ValueError(f"R-LASA manifold must be one of {MANIFOLDS}, got {manifold!r}")


def available_shapes(manifold: str = "uq", root: Path | str | None = None) -> tuple[str, ...]:
    """The shape names with a file for ``manifold`` under ``root`` (default: the vendored
    data), sorted."""
    _check_manifold(manifold)
    folder, suffix, _, _ = _LAYOUT[manifold]
    base = Path(DATA_DIR if root is None else root) / folder
    return tuple(sorted(p.name[: -len(suffix)] for p in base.glob(f"*{suffix}")))


def rlasa_path(shape: str, manifold: str = "uq", root: Path | str | None = None) -> Path:
    """The file of one shape on one manifold (it need not exist)."""
    _check_manifold(manifold)
    if not isinstance(shape, str) or not _NAME.match(shape):
        raise ValueError(f"an R-LASA shape name is letters, digits and '_', got {shape!r}")
    folder, suffix, _, _ = _LAYOUT[manifold]
    return Path(DATA_DIR if root is None else root) / folder / f"{shape}{suffix}"


def _read_structs(path: Path, manifold: str) -> list:
    """The demonstration structs of a file; ValueError naming the file otherwise."""
    import scipy.io

    if not path.is_file():
        shapes = available_shapes(manifold, path.parent.parent)
        raise ValueError(f"R-LASA file {path} not found; shapes there: "
                         f"{', '.join(shapes) if shapes else 'none'}")
    _, _, var, _ = _LAYOUT[manifold]
    try:
        data = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except Exception as exc:  # noqa: BLE001 -- scipy raises many types on a corrupt file
        raise ValueError(f"R-LASA file {path} is unreadable ({type(exc).__name__}: {exc})"
                         ) from None
    if var not in data:
        raise ValueError(f"R-LASA file {path} has no variable {var!r}")
    structs = np.atleast_1d(data[var])
    if structs.dtype != object or len(structs) < 2:
        raise ValueError(f"R-LASA file {path}: {var!r} must be a struct array of at least 2 "
                         f"demonstrations, got {structs.dtype} of shape {structs.shape}")
    return list(structs)


def _raw_demo(path: Path, i: int, demo, manifold: str) -> tuple[np.ndarray, float]:
    """(points (T, n) in the project's coordinates, dt) of one demonstration, checked."""
    from models.manifolds import ON_MANIFOLD_ATOL

    where = f"R-LASA file {path}, demonstration {i}"
    _, _, _, key = _LAYOUT[manifold]
    try:
        raw = np.asarray(getattr(demo, key), dtype=np.float64)
        dt = float(np.asarray(demo.dt, dtype=np.float64))
    except (AttributeError, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: needs numeric fields {key!r} and 'dt' ({exc})") from None
    want = (4,) if manifold == "uq" else (2, 2)
    if raw.ndim != len(want) + 1 or raw.shape[:-1] != want or raw.shape[-1] < 2:
        raise ValueError(f"{where}: {key!r} must have shape {(*want, 'T')} with T >= 2, got "
                         f"{raw.shape}")
    if not np.isfinite(raw).all():
        raise ValueError(f"{where}: {key!r} has non-finite values (NaN or inf)")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"{where}: dt must be a positive number, got {dt!r}")
    if manifold == "uq":
        points = raw[[1, 2, 3, 0]].T  # (w, x, y, z) -> (x, y, z, w)
        err = np.abs(np.linalg.norm(points, axis=1) - 1.0)
        if err.max() > ON_MANIFOLD_ATOL:
            raise ValueError(f"{where}: sample {int(err.argmax())} is not a unit quaternion "
                             f"(| |q| - 1 | = {err.max():.3g} > {ON_MANIFOLD_ATOL:g})")
        return points / np.linalg.norm(points, axis=1, keepdims=True), dt
    points = raw.transpose(2, 0, 1).reshape(-1, 4)  # (2, 2, T) -> (T, 4), row-major
    reason = _manifold("spd").check_point(torch.from_numpy(points), atol=ON_MANIFOLD_ATOL)
    if reason is not None:
        raise ValueError(f"{where}: {reason.replace('matrix', 'sample', 1)}")
    return points, dt


@dataclass
class RLasaSkill(DemoSet):
    """One R-LASA shape on S^3 or SPD(2) (a ``DemoSet``): positions in the manifold's ambient
    coordinates (n = 4 both ways: (x, y, z, w); the row-major 2x2 matrix), velocities in
    manifold units per second; ``manifold_name`` is "uq" or "spd"."""

    manifold_name: str


def _goal(manifold: str, path: Path, raws: list[np.ndarray]) -> np.ndarray:
    """The common end of the demonstrations (the first one's; every other within GOAL_ATOL)."""
    m = _manifold(manifold)
    goal = raws[0][-1]
    if manifold == "uq" and goal[3] < 0:
        goal = -goal
    for i, p in enumerate(raws):
        end = -p[-1] if manifold == "uq" and p[-1] @ goal < 0 else p[-1]  # q ~ -q
        d = m.dist(torch.from_numpy(end), torch.from_numpy(goal)).item()
        if d > GOAL_ATOL:
            raise ValueError(f"R-LASA file {path}, demonstration {i}: ends {d:.3g} from the "
                             f"first demonstration's end (> {GOAL_ATOL:g}); no common goal")
    return goal


def load_rlasa(shape: str, manifold: str = "uq", *, subsample: int = DEFAULT_SUBSAMPLE,
               held_out: int = DEFAULT_HELD_OUT, dtype: torch.dtype = torch.float64,
               root: Path | str | None = None, unit_goal: bool = False) -> RLasaSkill:
    """One R-LASA shape on ``manifold`` ("uq": S^3, "spd": SPD(2)); see the module docstring.

    subsample: keep every k-th of the samples per demonstration (and the last).
    held_out:  index of the demonstration kept out of training, for the test metrics.
    root:      folder with ``uq/`` and ``spd/`` (default: the vendored data).
    unit_goal: SPD only: divide every matrix by the goal's mean eigenvalue (R-LASA's 100), so
               that the goal is I.  X -> a X is an isometry of the affine-invariant metric
               (distances, and so every metric of the study, are unchanged), and near I the
               ambient (Frobenius) size of a velocity is its Riemannian size, which the
               models' magnitude and time horizon are measured in (at 100 I it is 100 times).
    """
    _check_manifold(manifold)
    check_subsample(subsample)
    path = rlasa_path(shape, manifold, root)
    structs = _read_structs(path, manifold)
    order = held_out_last(len(structs), held_out)
    raws, dts = zip(*(_raw_demo(path, i, d, manifold) for i, d in enumerate(structs)),
                    strict=True)
    goal = _goal(manifold, path, list(raws))
    if unit_goal and manifold == "spd":
        scale = 0.5 * (goal[0] + goal[3])
        raws, goal = [p / scale for p in raws], goal / scale
    m = _manifold(manifold)
    goal_t = torch.as_tensor(goal, dtype=dtype)
    demos, times = [], []
    for i in order:
        points = (on_goal_hemisphere(sign_continuous(raws[i]), goal) if manifold == "uq"
                  else raws[i])
        idx = subsample_indices(len(points), subsample)
        x = torch.as_tensor(points[idx], dtype=dtype)
        t = torch.as_tensor(idx * dts[i], dtype=dtype)
        demos.append((x, log_velocities(m, x, t)))
        times.append(t)
    radius = max(m.dist(x, goal_t.expand_as(x)).max().item() for x, _ in demos)
    return RLasaSkill(name=shape, manifold_name=manifold, manifold=m, goal=goal_t,
                      train_demos=demos[:-1], test_demo=demos[-1], times=times, radius=radius,
                      subsample=subsample, held_out=held_out)
