"""The models: RSDS (paper eq. 5) and the EuclideanFlow baselines, thin modules over pure math.

    xdot = k(x) * tanh(d(x, x*) / goal_radius) * u / |u|,   u = D psi*(y) g_n(y),  y = psi(x),

with psi from ``flow.py``, the pullback from ``pullback.py``, g_n, r, k from ``field.py``.
y* = psi(x*) is recomputed from the weights on every call, so x* is exactly the equilibrium.

``RSDS``: psi acts on the data manifold (a neural manifold ODE), g_n uses its Log, the RBF
uses its geodesic distance.  ``EuclideanFlow``: psi is a neural ODE on the ambient R^n, g_n and
the RBF are Euclidean, the pullback is J^-1; ``projected=True`` projects the velocity onto
the data manifold's tangent space (and rollouts then use Exp).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from . import flow as _flow
from ._checks import Check, boolean, int_in, number_in, one_of, optional
from .field import RBFMagnitude, canonical_field, goal_factor, safe_normalize
from .manifolds import ON_MANIFOLD_ATOL, Euclidean, Manifold
from .pullback import constrained_pullback, pullback_matrix, pullback_solve

# The model kinds, the one list: model files, ``train``'s method, the trainer and ``rsds eval``.
MODEL_KINDS = ("rsds", "euclidean_flow", "projected_euclidean_flow")

# name: (default, check returning the reason a value is refused, or None)
HYPER_SCHEMA: dict[str, tuple[Any, Check]] = {
    "flow": (True, boolean),
    "width": (32, int_in(1, 1024)),
    "hidden_layers": (3, int_in(1, 16)),
    "n_charts": (4, int_in(1, 256)),
    "steps_per_chart": (8, int_in(1, 4096)),
    "solver": ("euler", one_of(sorted(_flow.SOLVERS))),
    "layer_lipschitz": (2.0, optional(number_in(0, 1e6))),
    "n_centers": (20, int_in(0, 4096)),
    "kappa_max": (3.0, number_in(0, 50.0)),
    "speed": (1.0, number_in(0, 1e9)),
    "goal_radius": (0.05, number_in(0, 1e9)),
    # the size the flow's network sees as one unit (EtaMLP); None: none (older models)
    "flow_scale": (None, optional(number_in(0, 1e6))),
}
REAL_HYPER = {name for name, (default, _) in HYPER_SCHEMA.items()
              if isinstance(default, float)} | {"flow_scale"}  # an int given becomes a float


def validate_hyper(hyper: Any) -> dict:
    """Complete ``hyper`` with defaults; ValueError naming the first bad entry."""
    if not isinstance(hyper, dict):
        raise ValueError(f"hyper-parameters must be a dict, got {type(hyper).__name__}")
    unknown = set(hyper) - set(HYPER_SCHEMA)
    if unknown:
        raise ValueError(f"unknown hyper-parameters {sorted(unknown)}; "
                         f"valid: {sorted(HYPER_SCHEMA)}")
    out = {}
    for name, (default, check) in HYPER_SCHEMA.items():
        value = hyper.get(name, default)
        reason = check(value)
        if reason is not None:
            raise ValueError(f"hyper-parameter {name!r} {reason}, got {value!r}")
        out[name] = float(value) if name in REAL_HYPER and value is not None else value
    return out


class _DiffeoField(nn.Module):
    """Shared machinery: a diffeomorphism on ``flow_manifold``, the latent geodesic field,
    the RBF magnitude on ``magnitude_manifold``."""

    kind = "abstract"

    def __init__(self, manifold: Manifold, attractor, hyper: dict | None = None, *,
                 flow_manifold: Manifold, magnitude_manifold: Manifold,
                 dtype: torch.dtype = torch.float64, seed: int | None = 0):
        super().__init__()
        if not isinstance(manifold, Manifold):
            raise ValueError(f"manifold must be a Manifold, got {type(manifold).__name__}")
        self.manifold = manifold
        self.flow_manifold = flow_manifold
        self.hyper = validate_hyper(hyper or {})
        attractor = torch.as_tensor(attractor, dtype=dtype).reshape(-1)
        manifold.assert_point(attractor, atol=ON_MANIFOLD_ATOL)
        # Not in the state dict: a model file carries the attractor once, validated.
        self.register_buffer("attractor", manifold.projx(attractor), persistent=False)
        self.metadata: dict[str, Any] = {}
        gen = None if seed is None else torch.Generator().manual_seed(seed)
        hp = self.hyper
        n = manifold.ambient_dim
        self.eta = _flow.EtaMLP(n, hp["width"], hp["hidden_layers"], hp["layer_lipschitz"],
                                dtype=dtype, generator=gen, scale=hp["flow_scale"],
                                centre=self.attractor) if hp["flow"] else None
        self.magnitude = RBFMagnitude(magnitude_manifold, hp["n_centers"], speed=hp["speed"],
                                      kappa_max=hp["kappa_max"], dtype=dtype)
        with torch.no_grad():  # valid (on-manifold) centres before k-means places them
            self.magnitude.centers.copy_(self.attractor.expand_as(self.magnitude.centers))

    # --- helpers --------------------------------------------------------------------------
    @property
    def dtype(self) -> torch.dtype:
        return self.attractor.dtype

    def _as_points(self, x) -> torch.Tensor:
        x = torch.as_tensor(x)
        if x.ndim != 2 or x.shape[-1] != self.manifold.ambient_dim:
            raise ValueError(f"expected points of shape (N, {self.manifold.ambient_dim}) on "
                             f"{self.manifold}, got {tuple(x.shape)}")
        return x.to(self.dtype)

    def _chart_kwargs(self) -> dict:
        hp = self.hyper
        return dict(n_charts=hp["n_charts"], steps_per_chart=hp["steps_per_chart"],
                    solver=hp["solver"])

    # --- psi and its inverse --------------------------------------------------------------
    def forward(self, x) -> torch.Tensor:
        """The module's output is the velocity; our code calls ``velocity`` / ``psi`` by name."""
        return self.velocity(x)

    def psi(self, x) -> torch.Tensor:
        """psi(x): (N, n) -> (N, n), the discrete map (identity without a flow)."""
        x = self._as_points(x)
        if self.eta is None:
            return x
        return _flow.integrate(self.flow_manifold, self.eta.function(), x, None,
                               **self._chart_kwargs())[0]

    def inverse(self, y, exact: bool = True, tol: float | None = None) -> torch.Tensor:
        """psi^-1(y): exact (fixed-point solve per step) or, with exact=False, the paper's
        reversed-time integration (error O(h), h = 1 / (n_charts * steps_per_chart))."""
        y = self._as_points(y)
        if self.eta is None:
            return y
        eta = self.eta.function()
        if exact:
            return _flow.inverse_exact(self.flow_manifold, eta, y, tol=tol,
                                       **self._chart_kwargs())
        return _flow.integrate(self.flow_manifold, eta, y, None, reverse=True,
                               **self._chart_kwargs())[0]

    def psi_with_frame(self, x: torch.Tensor):
        """(y, ex, jex): psi(x), an orthonormal basis ex (N, d, n) of T_x and its images
        jex = D psi(x) ex (exact for the discrete psi)."""
        ex = self.flow_manifold.tangent_basis(x)
        if self.eta is None:
            return x, ex, ex
        y, jex = _flow.integrate(self.flow_manifold, self.eta.function(), x, ex,
                                 **self._chart_kwargs())
        return y, ex, jex

    def jacobian(self, x) -> torch.Tensor:
        """Ambient Jacobian of the discrete psi, (N, n, n) (columns J e_i)."""
        x = self._as_points(x)
        eye = torch.eye(x.shape[-1], dtype=x.dtype).expand(x.shape[0], -1, -1)
        if self.eta is None:
            return eye.clone()
        return _flow.integrate(self.flow_manifold, self.eta.function(), x, eye,
                               **self._chart_kwargs())[1].transpose(-1, -2)

    def pullback(self, x, v=None) -> torch.Tensor:
        """D psi* at y = psi(x): the (N, n, n) matrix mapping T_y to T_x, or, given v (N, n)
        in T_y, its image (N, n)."""
        x = self._as_points(x)
        y, ex, jex = self.psi_with_frame(x)
        fy = self.flow_manifold.tangent_basis(y)
        if v is None:
            return pullback_matrix(ex, jex, fy)
        return pullback_solve(ex, jex, fy, torch.as_tensor(v, dtype=x.dtype))

    def constrained_pullback(self, x) -> torch.Tensor:
        """Paper eq. 6 (spheres only): (N, n, n)."""
        x = self._as_points(x)
        return constrained_pullback(self.jacobian(x), x)

    @property
    def latent_attractor(self) -> torch.Tensor:
        """y* = psi(x*), recomputed from the current weights, (n,)."""
        return self.psi(self.attractor.unsqueeze(0))[0]

    # --- the field ------------------------------------------------------------------------
    def latent_direction(self, x: torch.Tensor):
        """(u / |u|, r): the pulled-back unit direction at x and the latent distance to y*."""
        if self.eta is None:
            return canonical_field(self.flow_manifold, x, self.attractor)
        # psi(x*) rides in the same batch: one integration instead of two.
        y, ex, jex = self.psi_with_frame(torch.cat([x, self.attractor.unsqueeze(0)]))
        y, ex, jex, y_star = y[:-1], ex[:-1], jex[:-1], y[-1]
        gn, r = canonical_field(self.flow_manifold, y, y_star)
        u = pullback_solve(ex, jex, self.flow_manifold.tangent_basis(y), gn)
        return safe_normalize(u), r

    def velocity(self, x) -> torch.Tensor:
        """Tangent velocities xdot (N, n) at points x (N, n); same dtype as a float input."""
        x_in = torch.as_tensor(x)
        x = self._as_points(x_in)
        direction, _ = self.latent_direction(x)
        # The goal factor uses the distance to x* on the magnitude's manifold, not the latent
        # distance r = |Log_y(y*)|: psi may squeeze a far-away band of the manifold close to y*,
        # and a factor of r would then stall trajectories there (measured on LASA Sshape:
        # 7% of the normal speed 0.5-1 rad from the goal). Any factor > 0 away from x* keeps
        # dV/dt < 0; near x* the pulled-back direction is -delta/|delta|, so v ~ -(k/rho) delta.
        d = self.magnitude.manifold.dist(x, self.attractor.expand_as(x))
        speed = self.magnitude(x) * goal_factor(d, self.hyper["goal_radius"])
        v = self._output(x, speed.unsqueeze(-1) * direction)
        return v.to(x_in.dtype) if x_in.is_floating_point() else v

    def _output(self, x, v):
        return self.manifold.proju(x, v)

    @property
    def rollout_manifold(self) -> Manifold:
        """The manifold whose Exp integrates this model's velocities (``rollout``)."""
        return self.manifold

    def max_step_lipschitz(self, x) -> torch.Tensor:
        """Per point, max over the chart steps of h |D inc|_2 (< 1: every step invertible)."""
        x = self._as_points(x)
        if self.eta is None:
            return torch.zeros(x.shape[0], dtype=x.dtype)
        return _flow.max_step_lipschitz(self.flow_manifold, self.eta.function(), x,
                                        **self._chart_kwargs())

    def extra_repr(self) -> str:
        return f"kind={self.kind}, manifold={self.manifold}, hyper={self.hyper}"


class RSDS(_DiffeoField):
    """Riemannian Stable Dynamical System on ``manifold`` with equilibrium ``attractor``."""

    kind = "rsds"

    def __init__(self, manifold: Manifold, attractor, hyper: dict | None = None, *,
                 dtype: torch.dtype = torch.float64, seed: int | None = 0):
        super().__init__(manifold, attractor, hyper, flow_manifold=manifold,
                         magnitude_manifold=manifold, dtype=dtype, seed=seed)

    @classmethod
    def geodesic(cls, manifold: Manifold, attractor, speed: float = 1.0,
                 goal_radius: float = 0.05, *, dtype: torch.dtype = torch.float64) -> "RSDS":
        """The latent system itself: psi = identity, constant magnitude,

            xdot = speed * tanh(d / goal_radius) * Log_x(x*) / |Log_x(x*)|,  d = dist(x, x*),

        so the speed is ``speed`` beyond ~2 goal radii (in the manifold's distance units: radians
        on spheres, metres on R^n, their root-sum-square on products) and goes smoothly to 0
        at the attractor (no chattering at the goal)."""
        model = cls(manifold, attractor, {"flow": False, "n_centers": 0, "speed": speed,
                                          "goal_radius": goal_radius}, dtype=dtype)
        model.metadata["skill"] = "geodesic"
        return model


class EuclideanFlow(_DiffeoField):
    """Baseline: a neural ODE diffeomorphism of the ambient R^n with a Euclidean canonical field
    and RBF (Euclideanizing-flows style); ``projected=True`` is Projected EuclideanFlow."""

    def __init__(self, manifold: Manifold, attractor, hyper: dict | None = None, *,
                 projected: bool = False, dtype: torch.dtype = torch.float64,
                 seed: int | None = 0):
        rn = Euclidean(manifold.ambient_dim)
        super().__init__(manifold, attractor, hyper, flow_manifold=rn, magnitude_manifold=rn,
                         dtype=dtype, seed=seed)
        self.projected = bool(projected)

    @property
    def kind(self) -> str:
        return "projected_euclidean_flow" if self.projected else "euclidean_flow"

    def _output(self, x, v):
        return self.manifold.proju(x, v) if self.projected else v

    @property
    def rollout_manifold(self) -> Manifold:
        return self.manifold if self.projected else self.flow_manifold


def build_model(kind: str, manifold: Manifold, attractor, hyper: dict | None = None, *,
                dtype: torch.dtype = torch.float64, seed: int | None = None):
    """A model of one of ``MODEL_KINDS`` (untrained: weights from ``seed``, or left for a
    state dict with seed=None); ValueError lists the kinds."""
    if kind not in MODEL_KINDS:
        raise ValueError(f"unknown model kind {kind!r}; valid kinds: {', '.join(MODEL_KINDS)}")
    if kind == "rsds":
        return RSDS(manifold, attractor, hyper, dtype=dtype, seed=seed)
    return EuclideanFlow(manifold, attractor, hyper, dtype=dtype, seed=seed,
                         projected=kind == "projected_euclidean_flow")
