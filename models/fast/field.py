"""``compile_field(model) -> FastField``: a trained model's velocity without torch at serve time.

The fast path is a snapshot of the model's weights (the spectral-norm-capped effective
weights, the RBF centres, widths and weights, y* = psi(x*)) handed to one compiled numba
kernel (``_field_kernels.velocity_batch``; the manifold verbs in ``_manifold_kernels``,
SPD(2)'s in ``_spd_kernels``, SPD(n)'s in ``_spdn_kernels``, the MLP in ``_mlp_kernels``)
that runs the training path's maths for each state (a batch in groups of states that share
each MLP pass): the same charts, Euler/RK4 steps, exact differential along the tangent frame,
d x d pullback solve, magnitude, goal factor and projection.  It agrees with
``model.velocity`` to float64 rounding (tested to 1e-9); it does not follow later changes to
the model's weights: compile again after training.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from ..manifolds import SPD, Euclidean, Manifold, Product, Sphere
from ..rsds import RSDS, EuclideanFlow
from ._field_kernels import normalise_batch, velocity_batch
from ._layout_kernels import group_size, pack, work_size
from ._manifold_kernels import EUCLID, SPDN, SPHERE
from ._manifold_kernels import SPD as SPD_FACTOR

_SOLVERS = {"euler": False, "rk4": True}
# the factors the kernels know (SPD(2) by its closed forms, SPD(n) otherwise by eigh)
_FACTOR_TYPES = {Euclidean: EUCLID, Sphere: SPHERE, SPD: SPD_FACTOR}
_MIN_CHUNK = 64  # states per thread below which splitting a batch does not pay
_CPUS = os.cpu_count() or 1
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _pool() -> ThreadPoolExecutor:
    """One process-wide pool of os.cpu_count() threads, created on first use."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(_CPUS, thread_name_prefix="rsds-fast")
        return _POOL


def _factors(manifold: Manifold) -> list[Manifold]:
    if isinstance(manifold, Product):
        return [g for f in manifold.factors() for g in _factors(f)]
    if type(manifold) in _FACTOR_TYPES:
        return [manifold]
    raise ValueError(f"the fast path does not support the manifold {manifold} "
                     f"({type(manifold).__name__}); supported: Euclidean, Sphere, SPD and "
                     "products of them")


def _code(factor: Manifold) -> int:
    """The kernels' factor type: SPD(2) has closed forms of its own, other SPD(n) the eigh
    kernels."""
    if type(factor) is SPD and factor.n != 2:
        return SPDN
    return _FACTOR_TYPES[type(factor)]


def _layout(manifold: Manifold):
    """(type, first coordinate, coordinates) per factor, and the intrinsic dims."""
    facs = _factors(manifold)
    ftype = np.array([_code(f) for f in facs], np.int64)
    fsize = np.array([f.ambient_dim for f in facs], np.int64)
    fstart = np.concatenate([[0], np.cumsum(fsize)[:-1]]).astype(np.int64)
    fdim = np.array([f.dim for f in facs], np.int64)
    return (ftype, fstart, fsize), fdim


def _f64(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().to(torch.float64).numpy())


def _network(model):
    """The MLP as (w_in, b_in, w_hid, b_hid, w_out, b_out), weights (fan_out, fan_in);
    a dummy one-unit network for models without a flow."""
    n = model.manifold.ambient_dim
    if model.eta is None:
        z = np.zeros
        return (z((1, n + 1)), z(1), z((0, 1, 1)), z((0, 1)), z((n, 1)), z(n))
    with torch.no_grad():
        weights, biases = model.eta.effective_parameters()
        ws = [_f64(w) for w in weights]
        bs = [_f64(b) for b in biases]
    width = bs[0].shape[0]
    w_hid = np.ascontiguousarray(np.stack(ws[1:-1])) if len(ws) > 2 \
        else np.zeros((0, width, width))
    b_hid = np.ascontiguousarray(np.stack(bs[1:-1])) if len(bs) > 2 else np.zeros((0, width))
    return (ws[0], bs[0], w_hid, b_hid, ws[-1], bs[-1])


class FastField:
    """The compiled velocity field of one model: ``velocity(x (N, n)) -> (N, n)``.

    Thread-safe: the kernel releases the GIL, and each calling thread gets its own work
    buffers (allocated on its first call, then reused: no query allocates beyond its output).

    ``group``: how many states of a batch run through psi in lock step, their MLP evaluations
    in one pass (``_layout_kernels.group_size`` by default); any group gives the same result
    bit for bit, only the speed differs."""

    def __init__(self, model, group: int | None = None):
        if type(model) not in (RSDS, EuclideanFlow):
            raise ValueError(f"the fast path supports RSDS and EuclideanFlow models, got "
                             f"{type(model).__name__}")
        hp = model.hyper
        if hp["solver"] not in _SOLVERS:
            raise ValueError(f"the fast path does not support the solver {hp['solver']!r}; "
                             f"supported: {sorted(_SOLVERS)}")
        self.kind = model.kind
        self.manifold = model.manifold
        self.ambient_dim = model.manifold.ambient_dim
        flay, fdim = _layout(model.flow_manifold)
        olay, _ = _layout(model.manifold)
        mag = model.magnitude
        with torch.no_grad():
            attractor = _f64(model.attractor)
            magnitude = (_layout(mag.manifold)[0], isinstance(mag.manifold, Product),
                         _f64(mag.centers), _f64(torch.exp(mag.log_sigma)), _f64(mag.weights),
                         float(mag.speed), float(mag.kappa_max), float(hp["goal_radius"]),
                         attractor)
        self._out_layout = olay
        charts = (int(hp["n_charts"]), int(hp["steps_per_chart"]), _SOLVERS[hp["solver"]])
        self.attractor = attractor
        project = bool(isinstance(model, RSDS) or model.projected)
        if group is None:
            group = group_size(int(fdim.sum()))
        if not (isinstance(group, int) and group >= 1):
            raise ValueError(f"group must be a positive int, got {group!r}")
        self.group = group
        self._fp, self._ip, y_slot = pack(self.ambient_dim, flay, fdim, model.eta is not None,
                                          _network(model), charts, attractor, magnitude, olay,
                                          project, group)
        self._work_size = work_size(self._ip)
        self._local = threading.local()  # one work buffer per calling thread
        # y* = psi(x*) by this kernel (a first call that also compiles or loads it), so that
        # x = x* gives y = y* bit for bit (then v is 0 up to the rounding of Log_y(y), ~1e-15,
        # as on the training path); any y* will do for that call: only ys is wanted
        y = np.empty((1, self.ambient_dim))
        self._kernel(attractor[None], np.empty_like(y), y)
        self.latent_attractor = y[0].copy()
        self._fp[y_slot] = self.latent_attractor

    def _scratch(self, n: int):
        """This thread's (work buffer, ys buffer of >= n rows): allocated once, reused."""
        local = self._local
        try:
            work, ys = local.work, local.ys
        except AttributeError:  # this thread's first call
            work = local.work = np.zeros(self._work_size)
            ys = local.ys = np.empty((1, self.ambient_dim))
        if ys.shape[0] < n:
            ys = local.ys = np.empty((max(n, 2 * ys.shape[0]), self.ambient_dim))
        return work, ys

    def _kernel(self, xs, out, ys=None):
        """The compiled call; ys defaults to this thread's scratch (the kernel reads only its
        first N rows, so it is passed whole: no view to make per call)."""
        if ys is None:
            work, ys = self._scratch(xs.shape[0])
        else:
            work = self._scratch(0)[0]
        return velocity_batch(xs, out, ys, self._fp, self._ip, work)

    def normalise_into(self, x: np.ndarray, atol: float, out: np.ndarray) -> int:
        """Check states from outside and put them on the manifold: out <- x (both (N, n)
        float64) with every sphere factor scaled to unit norm.  Returns the first row that is
        not finite or has a sphere factor further than ``atol`` from unit norm (out is then
        incomplete), or -1 when every row is valid."""
        if x.ndim != 2 or x.shape != out.shape or x.shape[1] != self.ambient_dim:
            raise ValueError(f"expected states and out of shape (N, {self.ambient_dim}), got "
                             f"{x.shape} and {out.shape}")
        ftype, fstart, fsize = self._out_layout
        return normalise_batch(x, ftype, fstart, fsize, float(atol), out)

    def velocity_into(self, xs: np.ndarray, out: np.ndarray, ys: np.ndarray) -> None:
        """``velocity`` into caller-owned buffers, without checks or copies: xs, out, ys are
        C-contiguous float64 (N, n) (ys receives psi(xs)); for a serving loop that reuses
        them.  Raises LinAlgError as ``velocity`` does."""
        bad = self._kernel(xs, out, ys)
        if bad >= 0:
            _singular(bad)

    def velocity(self, x: np.ndarray, threads: int = 1) -> np.ndarray:
        """Tangent velocities (N, n) at states x (N, n); float64 (float32 in, float32 out).

        ``threads`` > 1 splits a large batch (>= 64 states a thread, at most one thread a core)
        over a process-wide pool (the kernel releases the GIL); same result bit for bit."""
        if (threads == 1 and type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 2
                and x.shape[1] == self.ambient_dim and x.flags.c_contiguous):
            out = np.empty_like(x)  # the serving case: nothing to convert or split
            bad = self._kernel(x, out)
            if bad >= 0:
                _singular(bad)
            return out
        x_in = np.asarray(x)
        if x_in.ndim != 2 or x_in.shape[1] != self.ambient_dim:
            raise ValueError(f"expected states of shape (N, {self.ambient_dim}) on "
                             f"{self.manifold}, got {x_in.shape}")
        xs = np.ascontiguousarray(x_in, dtype=np.float64)
        out = np.empty_like(xs)
        n = xs.shape[0]
        chunks = 1 if threads == 1 else max(1, min(int(threads), n // _MIN_CHUNK, _CPUS))
        if chunks == 1:
            bad = self._kernel(xs, out)
        else:
            edges = np.linspace(0, n, chunks + 1).astype(int)
            parts = list(zip(edges[:-1], edges[1:], strict=True))
            futures = [_pool().submit(self._kernel, xs[a:b], out[a:b]) for a, b in parts]
            bads = [f.result() for f in futures]
            bad = next((a + r for (a, _), r in zip(parts, bads, strict=True) if r >= 0), -1)
        if bad >= 0:
            _singular(bad)
        return out.astype(np.float32) if x_in.dtype == np.float32 else out

    def __repr__(self) -> str:
        return f"<FastField {self.kind} on {self.manifold}>"


def _singular(row: int):
    raise np.linalg.LinAlgError(f"state {row}: the pullback matrix D psi is singular or not "
                                "finite (a non-finite state, an SPD factor that is not "
                                "positive definite, or psi is not a diffeomorphism there)")


def compile_field(model) -> FastField:
    """The fast velocity path of a model (RSDS, EuclideanFlow, projected or not, RSDS.geodesic).

    Raises ValueError for a model it does not support (another class, manifold or solver), so
    that the caller can fall back to ``model.velocity``.  The first call in a fresh
    environment compiles the kernel (cached on disk by numba afterwards)."""
    return FastField(model)
