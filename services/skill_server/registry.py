"""The skills a server hosts: loading from model directories, validation, hot swap.

A skill is a name bound to one model version. Replacing the binding is one reference
assignment, so a query that has looked its skill up keeps using that model to the end: a swap
always happens between two queries, never inside one.
"""

from __future__ import annotations

import functools
import logging
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

import models
from models.fast import FastField, compile_field
from models.manifolds import ON_MANIFOLD_ATOL, pose_manifold
from protocol import MAX_BATCH, ErrorCode, ProtocolError, encode_with_array
from protocol.keys import check_name
from services.model_store import version_of

log = logging.getLogger("rsds.skill_server")

SCRATCH_MAX_STATES = 16  # batches up to this size reuse per-thread buffers (the 1 kHz case)
# A large batch is split over the machine's cores (FastField.velocity: at least 64 states a
# thread, the same result bit for bit): on 2 cores 1.5-2x the states a second of one thread.
BATCH_THREADS = os.cpu_count() or 1
_scratch = threading.local()

BUILTIN_ATTRACTOR = np.array([0.5, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0])  # hand down, (x, y, z, w)


def geodesic_pose_model(attractor: torch.Tensor):
    """The built-in geodesic skill's field on R^3 x S^3 toward ``attractor`` (also the
    no-learning reference of the pose benchmarks)."""
    return models.RSDS.geodesic(pose_manifold(), attractor, speed=0.25, goal_radius=0.05)


def builtin_skills() -> dict[str, object]:
    """Skills every server hosts before any model is trained: the geodesic field on R^3 x S^3.

    It is the RSDS latent system with the identity diffeomorphism, a true stable DS toward
    ``BUILTIN_ATTRACTOR``; goal shifts move it anywhere.
    """
    model = geodesic_pose_model(torch.as_tensor(BUILTIN_ATTRACTOR, dtype=torch.float64))
    model.metadata.update({"skill": "geodesic", "version": 1,
                           "description": "geodesic field toward the attractor"})
    return {"geodesic": model}


@functools.lru_cache(maxsize=16)
def _one_state_head(n: int) -> bytes:
    return encode_with_array({}, "x", np.zeros((1, n)))[:-8 * n]


@dataclass(frozen=True)
class HostedSkill:
    """One model version served under a skill name."""

    name: str
    model: object
    version: int
    source: str
    attractor: np.ndarray = field(repr=False)
    ambient_dim: int = 0
    unit_slices: tuple[slice, ...] | None = field(default=None, repr=False)
    fast: FastField | None = field(default=None, repr=False, compare=False)  # serve-time kernel

    @classmethod
    def of(cls, name: str, model, version: int, source: str) -> "HostedSkill":
        attractor = model.attractor.detach().cpu().numpy().astype(np.float64)
        try:
            fast = compile_field(model)  # the same maths without autograd (models/fast)
        except ValueError as exc:  # a model the fast path does not know (another class or
            # solver): serve it with torch, the same maths at ~100x the time
            log.warning("skill %r v%s: no fast path (%s); serving with the torch path", name,
                        version, exc)
            fast = None
        return cls(name, model, int(version), source, attractor, int(model.manifold.ambient_dim),
                   _unit_slices(model.manifold.spec()), fast)

    @property
    def request_head(self) -> bytes:
        """The bytes of a velocity request for one float64 state, before its data:
        ``encode_with_array`` packs the data last, as a bin of exactly 8 n bytes, so a request
        that starts with these bytes and has 8 n more holds one state and nothing else."""
        return _one_state_head(self.ambient_dim)

    def check_states(self, x: np.ndarray) -> np.ndarray:
        """Validate a batch of states at the boundary; return it as (N, n) float64."""
        if x.dtype not in (np.float64, np.float32):
            raise _invalid(f"states must be float32 or float64, got {x.dtype}")
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2:
            raise _invalid(f"states must have shape (N, {self.ambient_dim}), got {list(x.shape)}")
        n_states, dim = x.shape
        if dim != self.ambient_dim:
            raise _invalid(f"skill {self.name!r} lives on {self.model.manifold} with "
                           f"{self.ambient_dim} coordinates; got {dim}")
        if n_states == 0:
            raise _invalid("empty batch: send at least one state")
        if n_states > MAX_BATCH:
            raise _invalid(f"batch of {n_states} states exceeds the limit of {MAX_BATCH}")
        if not np.isfinite(x).all():
            bad = int(np.flatnonzero(~np.isfinite(x).all(axis=1))[0])
            raise _invalid(f"state {bad} contains NaN or Inf")
        x = np.array(x, dtype=np.float64)
        manifold = self.model.manifold
        if self.unit_slices is not None:  # the common case, in numpy: a few microseconds
            norms = [np.sqrt(np.einsum("ij,ij->i", x[:, sl], x[:, sl])) for sl in self.unit_slices]
            bad = np.zeros(n_states, dtype=bool)
            for n in norms:
                bad |= np.abs(n - 1.0) > ON_MANIFOLD_ATOL
            if not bad.any():
                for sl, n in zip(self.unit_slices, norms, strict=True):
                    x[:, sl] /= n[:, None]
                return x
            row = int(np.flatnonzero(bad)[0])
        else:
            xt = torch.from_numpy(x)
            if not manifold.check_point(xt, atol=ON_MANIFOLD_ATOL):
                return manifold.projx(xt).numpy()
            # the slow path, only to name the first bad row
            row = next(i for i in range(n_states)
                       if manifold.check_point(xt[i:i + 1], atol=ON_MANIFOLD_ATOL))
        reason = manifold.check_point(torch.from_numpy(x[row:row + 1]), atol=ON_MANIFOLD_ATOL)
        if self.unit_slices is None:  # SPD: "matrix 0 is not positive definite: ..."
            raise _invalid(f"state {row} is off {manifold}: "
                           f"{reason.replace('matrix 0 is', 'the matrix (row-major) is', 1)}")
        raise _invalid(f"state {row} is off {manifold}: {reason} (sphere factors, e.g. a "
                       "quaternion (x, y, z, w), must have unit norm)")

    def reply(self, x: np.ndarray) -> bytes:
        """The reply payload of a velocity query for its decoded states ``x``; ProtocolError
        for states that ``check_states`` refuses (with its reason)."""
        return self.encode_reply(self.served_velocity(x))

    def served_velocity(self, x: np.ndarray) -> np.ndarray:
        """The velocities (N, n) a velocity query for the states ``x`` is answered with;
        ProtocolError for states that ``check_states`` refuses (with its reason).

        The serving hot path: with the fast kernel and float64 states of the right shape, the
        check and the normalisation are one compiled call and the buffers are reused per
        thread (the array returned is this thread's buffer, valid until its next call; the
        reply's encoding copies it).  Anything else takes the general path (``check_states``,
        ``velocity``), with the same result."""
        fast = self.fast
        n = self.ambient_dim
        if x.ndim == 1:  # one state, as check_states accepts it
            x = x[None, :]
        if (fast is None or x.dtype != np.float64 or x.ndim != 2 or x.shape[1] != n
                or not 0 < x.shape[0] <= SCRATCH_MAX_STATES or not x.flags.c_contiguous):
            return self.velocity(self.check_states(x))
        xn, out, ys = _buffers(x.shape)
        if fast.normalise_into(x, ON_MANIFOLD_ATOL, xn) >= 0:
            # refused: check_states raises with the reason and the row (or, at the rounding
            # edge of the tolerance, accepts; then it is served the general way)
            return self.velocity(self.check_states(x))
        fast.velocity_into(xn, out, ys)
        return out

    def encode_reply(self, xdot: np.ndarray) -> bytes:
        """The reply payload for velocities ``xdot`` (N, n) of this skill."""
        return encode_with_array({"skill": self.name, "model_version": self.version}, "xdot", xdot)

    def velocity(self, x: np.ndarray) -> np.ndarray:
        """Velocities (N, n) at validated states (N, n)."""
        if self.fast is not None:
            return self.fast.velocity(x, threads=_batch_threads())
        with torch.no_grad():
            return self.model.velocity(torch.from_numpy(x)).numpy()

    def info(self) -> dict:
        meta = {k: v for k, v in self.model.metadata.items() if k not in ("loss_history",)}
        return {
            "skill": self.name,
            "model_version": self.version,
            "manifold": self.model.manifold.spec(),
            "manifold_name": str(self.model.manifold),
            "ambient_dim": self.ambient_dim,
            "dim": int(self.model.manifold.dim),
            "attractor": self.attractor,
            "kind": self.model.kind,
            "source": self.source,
            "metadata": meta,
        }


def _batch_threads() -> int:
    """``BATCH_THREADS``, but one in real-time mode: the pool's threads would inherit SCHED_FIFO
    and could hold every core away from the simulator's 1 kHz loop for the whole batch."""
    realtime = hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == os.SCHED_FIFO
    return 1 if realtime else BATCH_THREADS


def _invalid(message: str) -> ProtocolError:
    return ProtocolError(ErrorCode.INVALID_ARGUMENT, message)


def _buffers(shape: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """This thread's (normalised states, velocities, psi) buffers of ``shape``, reused from
    query to query: a velocity worker serves one query at a time, and the reply copies out."""
    cache = getattr(_scratch, "buffers", None)
    if cache is None:
        cache = _scratch.buffers = {}
    bufs = cache.get(shape)
    if bufs is None:
        bufs = cache[shape] = (np.empty(shape), np.empty(shape), np.empty(shape))
    return bufs


def _unit_slices(spec: dict) -> tuple[slice, ...] | None:
    """Coordinate slices that must have unit norm, for manifolds made of R^n and S^d factors;
    None for anything else (then the manifold's own check runs)."""
    factors = spec["factors"] if spec.get("type") == "product" else [spec]
    slices, start = [], 0
    for f in factors:
        if f.get("type") == "euclidean":
            start += int(f["dim"])
        elif f.get("type") == "sphere":
            slices.append(slice(start, start + int(f["dim"]) + 1))
            start += int(f["dim"]) + 1
        else:
            return None
    return tuple(slices)


def name_and_version(path: Path, model) -> tuple[str, int]:
    """A file's skill name and version: from its metadata, else from ``<skill>/<version>.rsds``
    (the model store's layout) or ``<skill>.rsds`` (version 1)."""
    meta = model.metadata
    stored = version_of(path.name)
    name = meta.get("skill") or (path.parent.name if stored is not None else path.stem)
    version = meta.get("version") or (stored if stored is not None else 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"model version must be a positive integer, got {version!r}")
    return check_name("skill", str(name)), int(version)


class SkillRegistry:
    """Name -> HostedSkill, thread-safe for one writer and many readers."""

    def __init__(self):
        self._skills: dict[str, HostedSkill] = {}
        self._lock = threading.Lock()  # serialises writers; readers read one dict reference

    def get(self, name: str) -> HostedSkill:
        skill = self._skills.get(name)
        if skill is None:
            available = ", ".join(sorted(self._skills)) or "none"
            raise ProtocolError(ErrorCode.NOT_FOUND,
                                f"unknown skill {name!r}; available: {available}")
        return skill

    def version(self, name: str) -> int | None:
        """The version served under ``name``, or None."""
        skill = self._skills.get(name)
        return None if skill is None else skill.version

    def names(self) -> list[str]:
        return sorted(self._skills)

    def all(self) -> list[HostedSkill]:
        return [self._skills[n] for n in sorted(self._skills)]

    def offer(self, name: str, model, version: int, source: str) -> bool:
        """Host ``model`` as ``name`` if it is newer than what is served; True if swapped."""
        check_name("skill", name)
        hosted = HostedSkill.of(name, model, version, source)
        with self._lock:
            current = self._skills.get(name)
            if current is not None and current.version >= hosted.version:
                return False
            skills = dict(self._skills)
            skills[name] = hosted
            self._skills = skills  # one reference assignment: readers see old or new, never half
        log.info("serving %s version %d from %s", name, hosted.version, source)
        return True

    def _read(self, path: Path):
        """(name, model, version) of a valid model file, or None (logged)."""
        try:
            model = models.load_model(path)
            name, version = name_and_version(path, model)
        except Exception as exc:  # a hostile file may raise anything; it must not stop the server
            log.warning("skipping model file %s: %s", path, exc)
            return None
        return name, model, version

    def load_dir(self, directory: Path) -> int:
        """Host the newest valid version of every skill under ``directory``; return skills loaded.

        In the store layout ``<skill>/<version>.rsds`` the versions of a skill are tried newest
        first, so a corrupt newest file falls back to the one before it; a flat ``<skill>.rsds``
        is one version."""
        directory = Path(directory)
        if not directory.is_dir():
            log.info("model directory %s does not exist (yet)", directory)
            return 0
        groups: dict[Path, list[Path]] = {}
        for path in directory.rglob("*.rsds"):
            group = path.parent if version_of(path.name) is not None else path
            groups.setdefault(group, []).append(path)
        loaded = 0
        for group in sorted(groups):
            for path in sorted(groups[group], key=_sort_key, reverse=True):
                found = self._read(path)
                if found is not None:
                    self.offer(*found, str(path))
                    loaded += 1
                    break
        return loaded


def _sort_key(path: Path):
    return (str(path.parent), version_of(path.name) or 0, path.name)
