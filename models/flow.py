"""The diffeomorphism psi: a neural manifold ODE integrated by the dynamic chart method.

    z' = f(z, t) = T_z(eta(z, t)),  t in [0, 1],  psi(x) = z(1) with z(0) = x.

T_z = ``Manifold.output_tangent_jvp`` reads the MLP's output as a tangent vector at z: the
paper's proju_z on spheres and Euclidean spaces (whose metric is the embedding's); on SPD the
output's coordinates are the coefficients in an orthonormal frame of the affine-invariant
metric at z, so that the flow's Riemannian speed is the network's output norm: with matrix
entries instead, a step of size e at a matrix with smallest eigenvalue l is a step of about
e / l in the metric, and training diverged into SPD's boundary (docs/results.md).

Chart i (of ``n_charts``) is centred at the state c where it starts, phi_i = Log_c, and in it
``steps_per_chart`` explicit steps of size h = 1 / (n_charts * steps_per_chart) solve the
equivalent Euclidean ODE (paper eq. 4)

    w' = F_c(w, t) = D Log_c(Exp_c(w)) f(Exp_c(w), t),   w(0) = 0,   chart end: Exp_c(w_K).

``psi`` *is* this discrete map.  Its differential is propagated forward exactly with it
(tangent frames through every primitive, see ``manifolds.base``), including the dependence
of each chart's centre on the start point: Euler in normal coordinates depends on where the
chart is centred, so eq. 9's fixed-centre block differential would be off by O(h) for the
discrete map.  The pullback (``pullback.py``) inverts the product of these step differentials
(one d x d solve instead of one per step, same operator as chaining A' = A (I + h DF)^-1).

All functions are pure and batched: points (N, n), frames (N, k, n).
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import shutil
from typing import Callable

import torch
from torch import nn

from .manifolds import Manifold

Tangent = torch.Tensor | None
EtaFn = Callable[[torch.Tensor, float, Tangent], tuple[torch.Tensor, Tangent]]


# --- eta: the MLP ---------------------------------------------------------------------------
class EtaMLP(nn.Module):
    """eta(z, t): R^n x R -> R^n, ``hidden_layers`` tanh layers of ``width``.

    With ``layer_lipschitz`` set, every weight matrix is rescaled to spectral norm <= that
    value (W / max(1, |W|_2 / L)), so Lip_z(eta) <= L^(hidden_layers + 1): this keeps each
    chart step w -> w + h F(w) invertible (h Lip(F) < 1) for moderate L; the trainer checks
    the step bound on samples (``max_step_lipschitz``).

    With a ``scale`` s (and the ``centre`` c, the attractor), eta(z, t) = s MLP((z - c) / s, t):
    the network sees the data at one size whatever their size in radians or metres (``train``:
    s = half the data extent, inputs within 2; a shape 0.3 rad across otherwise lies in the
    nearly linear part of the first tanh layer), and the flow moves points by the data's size.
    s cancels in Lip_z(eta), so the step bound above is unchanged.  The map is folded into the
    first and last layers (``effective_parameters``): every consumer of the weights, the
    compiled path included, computes the same function.  scale None: MLP(z, t) (models before
    the scale existed).
    """

    def __init__(self, n: int, width: int, hidden_layers: int, layer_lipschitz: float | None,
                 *, dtype=torch.float64, generator: torch.Generator | None = None,
                 scale: float | None = None, centre: torch.Tensor | None = None):
        super().__init__()
        self.layer_lipschitz = layer_lipschitz
        self.scale = scale
        # Not in the state dict: the model carries the attractor once (``_DiffeoField``).
        self.register_buffer("centre", torch.zeros(n, dtype=dtype) if centre is None
                             else centre.to(dtype).reshape(n).clone(), persistent=False)
        sizes = [n + 1] + [width] * hidden_layers + [n]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / fan_in**0.5  # torch.nn.Linear's default initialisation
            w = (torch.rand(fan_out, fan_in, generator=generator, dtype=dtype) * 2 - 1) * bound
            b = (torch.rand(fan_out, generator=generator, dtype=dtype) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def effective_weights(self) -> list[torch.Tensor]:
        """The weights after the spectral cap (before the scale is folded in)."""
        if self.layer_lipschitz is None:
            return list(self.weights)
        out = []
        for w in self.weights:
            sigma = torch.linalg.matrix_norm(w, ord=2)
            out.append(w / torch.clamp(sigma / self.layer_lipschitz, min=1.0))
        return out

    def effective_parameters(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """(weights, biases) of the plain tanh MLP that computes eta: the capped weights with
        the scale folded in, W_0 z / s - W_0 c / s as first layer and s times the last."""
        ws, bs = self.effective_weights(), list(self.biases)
        if self.scale is None:
            return ws, bs
        n = self.centre.shape[0]
        w0 = ws[0][:, :n] / self.scale
        bs[0] = bs[0] - w0 @ self.centre
        ws[0] = torch.cat([w0, ws[0][:, n:]], dim=1)
        ws[-1] = ws[-1] * self.scale
        bs[-1] = bs[-1] * self.scale
        return ws, bs

    def function(self) -> EtaFn:
        """A pure eta_jvp(z, t, dz) -> (eta, d eta) with the current (capped) weights."""
        ws, bs = self.effective_parameters()
        return lambda z, t, dz: mlp_jvp(ws, bs, z, t, dz)


def mlp_jvp(ws, bs, z, t, dz):
    """tanh MLP on [z, t] and its derivative along the z-frame dz (N, k, n) (t is fixed).

    ws[i] (out, in) as in nn.Linear; the first layer's last input column multiplies t."""
    n = z.shape[-1]
    w0 = ws[0][:, :n].T
    h = torch.addmm(t * ws[0][:, n] + bs[0], z, w0) if z.ndim == 2 else \
        z @ w0 + (t * ws[0][:, n] + bs[0])
    dh = None if dz is None else dz @ w0
    for w, b in zip(ws[1:], bs[1:], strict=True):
        a = torch.tanh(h)
        wt = w.T
        if dh is not None:
            dh = ((1 - a * a).unsqueeze(-2) * dh) @ wt
        h = torch.addmm(b, a, wt) if a.ndim == 2 else a @ wt + b
    return h, dh


# --- one chart step ---------------------------------------------------------------------------
def chart_field(m: Manifold, eta: EtaFn, c, w, t, dc, dw, at_centre: bool = False):
    """F_c(w, t) and its derivative along the frames of c and w.

    ``at_centre`` (w = 0 and dw = 0, a chart's first step): F = f(c, t) and dF = df, since
    D Log_c at c is the identity for every c."""
    if at_centre:
        e, de = eta(c, t, dc)
        return m.output_tangent_jvp(c, e, dc, de)
    z, dz, cache = m.chart_map_jvp(c, w, dc, dw)
    e, de = eta(z, t, dz)
    xi, dxi = m.output_tangent_jvp(z, e, dz, de)
    return m.chart_velocity_jvp(c, w, xi, dc, dw, dxi, cache=cache)


def _axpy(a, x, y):
    return None if x is None else x + a * y


def euler_increment(m, eta, c, w, t, h, dc, dw, at_centre=False):
    return chart_field(m, eta, c, w, t, dc, dw, at_centre)


def rk4_increment(m, eta, c, w, t, h, dc, dw, at_centre=False):
    k1, d1 = chart_field(m, eta, c, w, t, dc, dw, at_centre)
    k2, d2 = chart_field(m, eta, c, w + 0.5 * h * k1, t + 0.5 * h, dc, _axpy(0.5 * h, dw, d1))
    k3, d3 = chart_field(m, eta, c, w + 0.5 * h * k2, t + 0.5 * h, dc, _axpy(0.5 * h, dw, d2))
    k4, d4 = chart_field(m, eta, c, w + h * k3, t + h, dc, _axpy(h, dw, d3))
    inc = (k1 + 2 * k2 + 2 * k3 + k4) / 6
    dinc = None if dw is None else (d1 + 2 * d2 + 2 * d3 + d4) / 6
    return inc, dinc


# Fixed-step solvers: w_{j+1} = w_j + h * increment(w_j, t_j).
SOLVERS = {"euler": euler_increment, "rk4": rk4_increment}


def get_solver(name: str):
    if name not in SOLVERS:
        raise ValueError(f"unknown solver {name!r}; valid solvers: {sorted(SOLVERS)}")
    return SOLVERS[name]


# --- compiled chart steps (training) -----------------------------------------------------------
# Graphs kept per solver: dynamo's default (8) is two models' worth, and a trainer process trains
# many (the graphs of one model: with and without a gradient on the chart's centre, times the
# chart's first step or not).
RECOMPILE_LIMIT = 64
_COMPILING = contextvars.ContextVar("compiled_steps", default=False)  # set by compiled_steps
_GRAPHS: dict = {}  # solver name -> its torch.compile'd increment, made on first use, kept


@contextlib.contextmanager
def compiled_steps(enabled: bool = True):
    """Within it, ``integrate`` runs each chart step that carries frames with gradients on (a
    training epoch's, not serving's nor the inverse's) as one ``torch.compile``d graph with
    its backward: an epoch is an ambient loop of ~11,000 small tensor ops whose cost is their
    dispatch, and a graph fuses them (docs/performance.md "Training speed").

    The values are the same as eager's: the graph computes the same ops in the same order, and
    the series pick their branch by ``torch.where`` instead of by counting (``_series``). t goes
    in as a 0-d tensor, so that one graph serves every step (a float would be a constant and
    compile a graph per step); a chart's first step (``at_centre``) is another graph. Needs
    the C++ compiler of torch's inductor backend; a process's first epoch pays the compile
    (15-30 s, about 5 with inductor's disk cache warm); each new batch shape, dtype or
    manifold compiles again (four graphs a model), kept up to ``RECOMPILE_LIMIT`` per solver,
    beyond which dynamo runs the step eagerly (slower, the same values)."""
    token = _COMPILING.set(enabled)
    try:
        with torch._dynamo.config.patch(recompile_limit=RECOMPILE_LIMIT) if enabled \
                else contextlib.nullcontext():
            yield
    finally:
        _COMPILING.reset(token)


def check_compiler() -> None:
    """ValueError unless the C++ compiler that ``compiled_steps`` needs is on the PATH (checked
    before training starts, not at its first epoch)."""
    if not shutil.which(os.environ.get("CXX") or "g++"):
        raise ValueError("compile_steps needs a C++ compiler for torch's inductor (g++, or $CXX); "
                         "install one (apt-get install g++) or train with compile_steps=False")


def _step_function(solver: str, framed: bool):
    """The increment of ``solver``: compiled inside ``compiled_steps`` for a framed step with
    gradients on, else eager."""
    eager = get_solver(solver)
    if not (_COMPILING.get() and framed and torch.is_grad_enabled()):
        return eager
    graph = _GRAPHS.get(solver)
    if graph is None:  # one wrapper for the process: its graphs serve every later model
        graph = _GRAPHS[solver] = torch.compile(eager, dynamic=False)

    def step(m, eta, c, w, t, h, dc, dw, at_centre=False):
        return graph(m, eta, c, w, torch.tensor(t, dtype=c.dtype), h, dc, dw, at_centre)

    return step


# --- psi, its reversed-time approximation, its exact inverse -----------------------------------
def integrate(m: Manifold, eta: EtaFn, x: torch.Tensor, dx: Tangent = None, *, n_charts: int,
              steps_per_chart: int, solver: str = "euler", reverse: bool = False):
    """psi(x) (or, with reverse=True, the paper's reversed-time approximation of psi^-1) and
    its exact differential along the frame dx (N, k, n) -> (y (N, n), dy (N, k, n) | None)."""
    inc_fn = _step_function(solver, dx is not None)
    total = n_charts * steps_per_chart
    h = (-1.0 if reverse else 1.0) / total
    z, dz = x, dx
    for i in range(n_charts):
        c, dc = z, dz
        w = torch.zeros_like(c)
        dw = None if dc is None else torch.zeros_like(dc)
        for j in range(steps_per_chart):
            k = i * steps_per_chart + j
            t = 1.0 - k / total if reverse else k / total
            inc, dinc = inc_fn(m, eta, c, w, t, h, dc, dw, at_centre=j == 0)
            w = w + h * inc
            dw = _axpy(h, dw, dinc)
        z, dz = m.expmap_jvp(c, w, dc, dw)
    return z, dz


class InverseNotConverged(RuntimeError):
    """The fixed-point inverse did not converge: a step of psi is not invertible there."""


def inverse_exact(m: Manifold, eta: EtaFn, y: torch.Tensor, *, n_charts: int,
                  steps_per_chart: int, solver: str = "euler", tol: float | None = None,
                  max_iter: int = 200) -> torch.Tensor:
    """psi^-1(y) for the discrete psi, to ``tol`` (default 1e-12 in float64).

    Per chart, from its end point z': guess the centre c (reversed-time chart), then
    (a) undo the K steps in chart c, each by the fixed point w = w' - h inc(c, w, t), which
        converges because h Lip(inc) < 1 (each step is a contraction away from identity),
    (b) move the centre to the recovered start, c <- Exp_c(w_0), until w_0 = 0, i.e. the chart
        really starts at its centre.  (b) only corrects the O(h^2)-per-step dependence of the
        Euler steps on the centre, so it contracts fast; both loops raise on failure.
    Runs without gradients (an evaluation tool, not part of training).
    """
    if y.shape[0] == 0:
        return y.detach().clone()
    inc_fn = get_solver(solver)
    if tol is None:
        tol = 1e-12 if y.dtype == torch.float64 else 1e-5
    total = n_charts * steps_per_chart
    h = 1.0 / total
    z = y
    with torch.no_grad():
        for i in reversed(range(n_charts)):
            z_end = z
            c = _reverse_one_chart(m, eta, z_end, i, steps_per_chart, total, inc_fn)
            for _outer in range(max_iter):
                w = m.logmap(c, z_end)
                for j in reversed(range(steps_per_chart)):
                    t = (i * steps_per_chart + j) / total
                    w_next = w
                    w = w_next - h * inc_fn(m, eta, c, w_next, t, h, None, None)[0]
                    for _ in range(max_iter):
                        w_new = w_next - h * inc_fn(m, eta, c, w, t, h, None, None)[0]
                        delta = (w_new - w).abs().max()
                        w = w_new
                        if delta <= tol:
                            break
                    else:
                        raise InverseNotConverged(
                            f"step {i * steps_per_chart + j} did not converge "
                            f"(last change {delta.item():.3g}); is h*Lip(F) < 1?")
                c = m.expmap(c, w)
                if w.abs().max() <= tol:
                    break
            else:
                raise InverseNotConverged(f"chart {i}: centre iteration did not converge")
            z = c
    return z


def _reverse_one_chart(m, eta, z_end, i, steps, total, inc_fn):
    h = -1.0 / total
    c = z_end
    w = torch.zeros_like(c)
    for j in reversed(range(steps)):
        t = (i * steps + j + 1) / total
        w = w + h * inc_fn(m, eta, c, w, t, h, None, None)[0]
    return m.expmap(c, w)


def max_step_lipschitz(m: Manifold, eta: EtaFn, x: torch.Tensor, *, n_charts: int,
                       steps_per_chart: int, solver: str = "euler") -> torch.Tensor:
    """max over the steps of h * |D_w inc(c, w, t)|_2 on T_c, per point (N,).

    A step w -> w + h inc(w) is invertible (and the fixed-point inverse converges) where this
    is < 1.  Used by the trainer as the invertibility check."""
    inc_fn = get_solver(solver)
    total = n_charts * steps_per_chart
    h = 1.0 / total
    worst = torch.zeros(x.shape[:-1], dtype=x.dtype)
    z = x
    with torch.no_grad():
        for i in range(n_charts):
            c = z
            basis = m.tangent_basis(c)  # (N, d, n)
            w = torch.zeros_like(c)
            for j in range(steps_per_chart):
                t = (i * steps_per_chart + j) / total
                inc, dinc = inc_fn(m, eta, c, w, t, h, None, basis)
                jac = basis @ dinc.transpose(-1, -2)  # (N, d, d) in the basis of T_c
                worst = torch.maximum(worst, h * torch.linalg.matrix_norm(jac, ord=2))
                w = w + h * inc
            z = m.expmap(c, w)
    return worst
