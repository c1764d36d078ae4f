"""SPD(n) with the affine-invariant metric: the manifold properties, the differentials the
chart method integrates with (against reverse-mode autograd and across two independent
formulas near repeated eigenvalues), refused points, and RSDS / model files on SPD(2)."""

import pytest
import torch
from torch.autograd.functional import jacobian

from models import RSDS, EuclideanFlow, load_model, model_from_bytes, model_to_bytes, save_model
from models.manifolds import SPD, manifold_from_spec

SEEDS = [0, 1, 2]
ATOL = 1e-10
GOAL = torch.tensor([100.0, 0.0, 0.0, 100.0], dtype=torch.float64)  # R-LASA's goal, 100 I


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _points(m, n, seed, center=None, radius=2.0):
    return m.random_uniform(n, generator=_gen(seed), center=center, radius=radius)


def _tangent(m, x, seed, k=None):
    """Random symmetric U with |U|_x of order one (whitened, so also for badly scaled x)."""
    shape = x.shape if k is None else (*x.shape[:-1], k, x.shape[-1])
    h = m.proju(x, torch.randn(shape, generator=_gen(seed + 100), dtype=x.dtype))
    g = torch.linalg.cholesky(x.reshape(*x.shape[:-1], m.n, m.n))
    if k is not None:
        g = g.unsqueeze(-3)
    h = h.reshape(*h.shape[:-1], m.n, m.n)
    return m.proju(x, (g @ h @ g.transpose(-1, -2)).reshape(shape))


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("seed", SEEDS)
def test_exp_log_dist_metric(n, seed):
    m = SPD(n)
    x = _points(m, 64, seed)
    y = _points(m, 64, seed + 7, center=x[0])
    assert m.check_point(x) is None and m.check_point(y) is None
    u = m.logmap(x, y)
    assert torch.allclose(m.expmap(x, u), y, rtol=1e-10, atol=1e-10)
    v = _tangent(m, x, seed)
    assert torch.allclose(m.logmap(x, m.expmap(x, v)), v, atol=1e-9)  # no cut locus
    assert m.logmap(x, x).abs().max() < ATOL
    assert torch.allclose(m.dist(x, y), m.dist(y, x), atol=ATOL)
    assert torch.allclose(m.dist(x, y), m.norm(x, u), atol=ATOL)
    assert torch.allclose(m.norm(x, u) ** 2, m.metric(x, u, u), atol=1e-9)
    for w in (u, v, m.proju(x, torch.randn(x.shape, generator=_gen(seed), dtype=x.dtype))):
        mat = w.reshape(-1, n, n)
        assert torch.equal(mat, mat.transpose(-1, -2)), "tangent vectors are symmetric"
        assert m.check_tangent(x, w, atol=1e-12) is None
    for i in range(3):  # a batch equals its items one by one
        assert torch.allclose(m.logmap(x[i], y[i]), u[i], atol=ATOL)
    # affine invariance: X -> A X A^T is an isometry
    a = torch.randn(n, n, generator=_gen(seed + 3), dtype=x.dtype) + 2 * torch.eye(n)
    ax, ay = ((a @ p.reshape(-1, n, n) @ a.T).reshape(p.shape) for p in (x, y))
    assert torch.allclose(m.dist(ax, ay), m.dist(x, y), atol=1e-8)


@pytest.mark.parametrize("seed", SEEDS)
def test_transport_is_an_isometry(seed):
    m = SPD(2)
    x, y = _points(m, 64, seed), _points(m, 64, seed + 1)
    u, v = _tangent(m, x, seed), _tangent(m, x, seed + 5)
    tu, tv = m.transp(x, y, u), m.transp(x, y, v)
    assert m.check_tangent(y, tu, atol=1e-12) is None
    assert torch.allclose(m.metric(y, tu, tv), m.metric(x, u, v), atol=1e-9)
    # along the geodesic, Log_x(y) arrives as -Log_y(x)
    assert torch.allclose(m.transp(x, y, m.logmap(x, y)), -m.logmap(y, x), atol=1e-9)
    assert torch.allclose(m.transp(x, x, u), u, atol=1e-10)


def test_projections_idempotent():
    m = SPD(2)
    x = _points(m, 32, 0)
    v = torch.randn(x.shape, generator=_gen(1), dtype=x.dtype)
    pv = m.proju(x, v)
    assert torch.equal(m.proju(x, pv), pv)
    assert torch.equal(m.projx(x), m.projx(m.projx(x)))
    assert torch.allclose(m.projx(x), x, atol=1e-12)
    bad = torch.tensor([[1.0, 2.0, 0.0, -1.0], [0.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, -3.0]],
                       dtype=torch.float64)
    p = m.projx(bad)
    assert m.check_point(p) is None and torch.equal(m.projx(p), p)


def test_spec_and_bad_specs():
    assert manifold_from_spec({"type": "spd", "n": 2}) == SPD(2)
    assert manifold_from_spec(SPD(3).spec()) == SPD(3) and str(SPD(2)) == "SPD2"
    assert (SPD(2).dim, SPD(2).ambient_dim, SPD(3).dim) == (3, 4, 6)
    for spec in ({"type": "spd"}, {"type": "spd", "n": 0}, {"type": "spd", "n": "2"},
                 {"type": "spd", "n": 2, "dim": 3}, {"type": "spd", "n": True}):
        with pytest.raises(ValueError, match="spd"):
            manifold_from_spec(spec)


def test_bad_points_are_refused_with_a_reason():
    m = SPD(2)
    good = GOAL.clone()
    assert m.check_point(good) is None
    cases = {
        "not symmetric": torch.tensor([1.0, 0.5, 0.0, 1.0], dtype=torch.float64),
        "not positive definite": torch.tensor([1.0, 2.0, 2.0, 1.0], dtype=torch.float64),
        "non-finite": torch.tensor([1.0, 0.0, 0.0, float("nan")], dtype=torch.float64),
        "4 coordinates": torch.ones(3, dtype=torch.float64),
    }
    for reason, x in cases.items():
        got = m.check_point(torch.stack([good, x]) if x.shape == good.shape else x)
        assert got is not None and reason in got, (reason, got)
        with pytest.raises(ValueError, match=reason):
            m.assert_point(x)
    assert "matrix 1" in m.check_point(torch.stack([good, cases["not positive definite"]]))
    assert m.check_point(torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)) is not None


def test_random_uniform_fills_the_geodesic_ball():
    m = SPD(2)
    x = _points(m, 2000, 3, center=GOAL, radius=1.5)
    d = m.dist(x, GOAL.expand_as(x))
    assert m.check_point(x) is None and d.max() <= 1.5 + 1e-9
    # uniform in the 3-ball of normal coordinates: P(d < r) = (r / 1.5)^3
    assert abs((d < 0.75).double().mean().item() - 0.125) < 0.03


def _frames_vs_jacobian(fn, args, frames):
    """Directional derivatives of fn along frames (each (N, k, n) or None) from the full
    reverse-mode Jacobian, per point."""
    jac = jacobian(fn, args)  # tuple over args of (N, n, N, n)
    out = 0
    for j, f in zip(jac, frames, strict=True):
        if f is not None:
            per_point = torch.einsum("iaib->iab", j)  # points are independent
            out = out + torch.einsum("iab,ikb->ika", per_point, f)
    return out


@pytest.mark.parametrize("seed", SEEDS)
def test_differentials_match_autograd(seed):
    m = SPD(2)
    c, y = _points(m, 6, seed), _points(m, 6, seed + 1)
    w = 0.7 * m.logmap(c, y)
    xi = _tangent(m, c, seed)
    dc, dw, dxi = (_tangent(m, c, seed + i, k=3) for i in (1, 2, 3))
    z, dz, cache = m.chart_map_jvp(c, w, dc, dw)
    assert torch.allclose(dz, _frames_vs_jacobian(m.expmap, (c, w), (dc, dw)), atol=1e-9)
    f, df = m.chart_velocity_jvp(c, w, xi, dc, dw, dxi, cache=cache)
    ref = _frames_vs_jacobian(m.chart_velocity, (c, w, xi), (dc, dw, dxi))
    assert torch.allclose(df, ref, atol=1e-8)
    assert torch.allclose(m.chart_velocity_jvp(c, w, xi, dc, None, None)[1],
                          _frames_vs_jacobian(m.chart_velocity, (c, w, xi), (dc, None, None)),
                          atol=1e-8)
    # F = D Log_c(z)[xi] (the chart ODE's right-hand side), dexp and dlog, through Log's own
    # gradient (the Daleckii-Krein backward)
    dlog_ref = _frames_vs_jacobian(m.logmap, (c, z), (None, xi.unsqueeze(1)))[:, 0]
    assert torch.allclose(f, dlog_ref, atol=1e-8)
    assert torch.allclose(m.dlog(c, z, xi), f, atol=1e-8)
    assert torch.allclose(m.dexp(c, w, xi), _frames_vs_jacobian(
        m.expmap, (c, w), (None, xi.unsqueeze(1)))[:, 0], atol=1e-9)
    assert torch.allclose(m.dexp(c, w, m.dlog(c, z, xi)), xi, atol=1e-8)
    pv, dpv = m.proju_jvp(c, xi, dc, dxi)
    assert torch.equal(pv, m.proju(c, xi)) and torch.allclose(dpv, m.proju(c, dxi))


@pytest.mark.parametrize("gap", [0.0, 1e-14, 1e-9, 1e-6, 1e-3])
def test_repeated_eigenvalues(gap):
    """At and near coinciding eigenvalues (the goal 100 I; W = 0 at every chart start) the
    two independent formulas for D log agree: Log's backward (divided differences of log,
    atanh series) and the chart velocity (a solve with Dexp by block matrix exponentials)."""
    m = SPD(2)
    c = GOAL.expand(4, 4).clone()
    eig = torch.tensor([[1.0, 1.0 + gap], [2.0, 2.0 * (1 + gap)], [1.0, 1.0], [0.5, 0.5 + gap]],
                       dtype=torch.float64)
    rot = torch.tensor([[0.8, -0.6], [0.6, 0.8]], dtype=torch.float64)
    y = (100 * rot @ torch.diag_embed(eig) @ rot.T).reshape(4, 4)
    xi = _tangent(m, c, 0)
    u = m.logmap(c, y)
    assert torch.isfinite(u).all() and torch.allclose(m.expmap(c, u), y, rtol=1e-12)
    assert torch.allclose(m.dist(c, y), torch.log(eig).norm(dim=-1), atol=1e-12)
    f = m.chart_velocity(c, u, xi)
    dlog_ref = _frames_vs_jacobian(m.logmap, (c, y), (None, xi.unsqueeze(1)))[:, 0]
    assert torch.isfinite(dlog_ref).all() and torch.allclose(f, dlog_ref, rtol=1e-9, atol=1e-9)
    dw = _tangent(m, c, 1, k=3)
    for w in (u, torch.zeros_like(u)):
        _, dz, cache = m.chart_map_jvp(c, w, dw, dw)
        _, df = m.chart_velocity_jvp(c, w, xi, dw, dw, dw, cache=cache)
        assert torch.isfinite(dz).all() and torch.isfinite(df).all()
    # gradients through Log and dist are finite at y = c
    yy = c.clone().requires_grad_(True)
    (m.logmap(c, yy).sum() + m.dist(c, yy).sum()).backward()
    assert torch.isfinite(yy.grad).all()


def test_float32():
    m = SPD(2)
    x64, y64 = _points(m, 32, 0, center=GOAL), _points(m, 32, 1, center=GOAL)
    x, y = x64.float(), y64.float()
    u = m.logmap(x, y)
    assert u.dtype == torch.float32 and m.check_point(x) is None
    assert torch.allclose(m.expmap(x, u), y, rtol=1e-4)
    assert torch.allclose(m.dist(x, y).double(), m.dist(x64, y64), rtol=1e-4, atol=1e-4)
    xi = _tangent(m, x64, 0)
    f64 = m.chart_velocity(x64, m.logmap(x64, y64), xi)
    f32 = m.chart_velocity(x, u, xi.float())
    assert torch.allclose(f32.double(), f64, rtol=1e-3, atol=1e-3 * f64.abs().max().item())


def _psi(model, x):
    # model.psi is the contract's name (issue 11); forward is the same map before the rename
    return model.psi(x) if hasattr(model, "psi") else model(x)


def _spd_rsds(seed=0):
    model = RSDS(SPD(2), GOAL, {"width": 8, "n_centers": 4, "n_charts": 2,
                                "steps_per_chart": 4}, seed=seed)
    g = _gen(seed)
    with torch.no_grad():
        mag = model.magnitude
        mag.centers.copy_(SPD(2).random_uniform(4, generator=g, center=GOAL, radius=1.0))
        mag.weights.copy_(0.3 * torch.rand(4, generator=g, dtype=torch.float64))
    return model


@pytest.mark.parametrize("seed", [0, 1])
def test_untrained_rsds_on_spd_is_tangent_and_decreases_v(seed):
    m = SPD(2)
    model = _spd_rsds(seed)
    x = _points(m, 64, seed + 10, center=GOAL, radius=1.5)
    with torch.no_grad():
        v = model.velocity(x)
        assert model.velocity(GOAL[None]).abs().max() < 1e-12
        for other in (RSDS.geodesic(m, GOAL), EuclideanFlow(m, GOAL, {"width": 8},
                                                            projected=True, seed=seed)):
            assert m.check_tangent(x, other.velocity(x), atol=1e-12) is None
    mats = v.reshape(-1, 2, 2)
    assert torch.isfinite(v).all() and torch.equal(mats, mats.transpose(-1, -2))
    # dV/dt = <grad V, xdot> with V(x) = |Log_{y*} psi(x)|^2 = dist(y*, psi(x))^2; SPD is open
    # in Sym(2), so the ambient gradient along a symmetric xdot is the derivative along the field
    xr = x.clone().requires_grad_(True)
    y_star = model.latent_attractor.detach()
    lyap = m.dist(y_star.expand_as(xr), _psi(model, xr)) ** 2
    (grad,) = torch.autograd.grad(lyap.sum(), xr)
    rate = (grad * v).sum(-1)
    assert (rate < 0).all(), f"V grows at {int((rate >= 0).sum())} of {len(rate)} states"


def test_model_file_round_trip_on_spd(tmp_path):
    model = _spd_rsds(2)
    model.metadata = {"skill": "spd"}
    path = tmp_path / "spd.rsds"
    save_model(model, path)
    x = _points(SPD(2), 20, 4, center=GOAL, radius=1.0)
    with torch.no_grad():
        want = model.velocity(x)
        for other in (load_model(path), model_from_bytes(model_to_bytes(model))):
            assert other.manifold == SPD(2) and other.metadata == model.metadata
            assert torch.equal(other.velocity(x), want)


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-3, 0.0999, 0.1001, 0.3, 1.0, 2.5])
def test_closed_form_2x2_exp_matches_block_matrix_exp(scale):
    """SPD(2)'s closed-form e^A, Dexp, D^2exp (models/manifolds/_expm.py) against
    torch.linalg.matrix_exp of the block-triangular matrices, on both sides of the series
    threshold s = r^2 = 1e-2 and at B = 0 exactly (A = m I, R-LASA's goal)."""
    from models.manifolds._expm import d2expm, d2expm_block, dexpm, dexpm_block, expm

    gen = _gen(int(scale * 1e4))

    def sym(k):
        a = torch.randn(k, 2, 2, generator=gen, dtype=torch.float64)
        return 0.5 * (a + a.transpose(-1, -2))

    eye = torch.eye(2, dtype=torch.float64)
    a = scale * sym(40) + torch.randn(40, 1, 1, generator=gen, dtype=torch.float64) * eye
    h1, h2 = sym(40), sym(40)
    scale_ref = torch.linalg.matrix_exp(a).abs().amax((-1, -2), keepdim=True)
    for got, want in ((expm(a), torch.linalg.matrix_exp(a)), (dexpm(a, h1), dexpm_block(a, h1)),
                      (d2expm(a, h1, h2), d2expm_block(a, h1, h2))):
        assert ((got - want).abs() / scale_ref).max() < 1e-13


def test_a_point_off_spd_becomes_nan_not_an_exception():
    """A rollout that runs into the boundary of SPD (a baseline's) must not stop a batch: the
    verbs give NaN for that point (the success criterion counts it as failed) and finite
    values for the others."""
    m = SPD(2)
    x = torch.tensor([[1.0, 0.0, 0.0, 1.0], [1.0, 2.0, 2.0, 1.0]], dtype=torch.float64)
    u = torch.tensor([[0.1, 0.0, 0.0, 0.1]] * 2, dtype=torch.float64)
    for out in (m.expmap(x, u), m.logmap(x, x[:1].expand_as(x)), m.projx(m.expmap(x, u))):
        assert torch.isfinite(out[0]).all() and torch.isnan(out[1]).all()


@pytest.mark.parametrize("seed", SEEDS)
def test_network_output_is_read_in_an_affine_orthonormal_frame(seed):
    """output_tangent: xi = G sym(E) G^T is symmetric, |xi|_X = |sym(E)|_F also where X is
    nearly singular (read as matrix entries it would be ~|E| / lambda_min), linear in E, and
    its frame derivative matches autograd."""
    m = SPD(2)
    x = _points(m, 6, seed)
    squeezed = torch.tensor([[1.0, 0.0], [0.0, 1e-6]], dtype=torch.float64)
    x = torch.cat([x, squeezed.reshape(1, 4)])
    e = torch.randn(x.shape, generator=_gen(seed + 5), dtype=x.dtype)
    e[-1] = torch.tensor([0.0, 0.3, 0.3, 1.0])  # a step along the small eigenvalue
    xi, _ = m.output_tangent_jvp(x, e, None, None)
    assert m.check_tangent(x, xi) is None
    s = m.proju(x, e)
    assert torch.allclose(m.norm(x, xi), s.norm(dim=-1), rtol=1e-9)
    assert m.norm(x[-1], s[-1]).item() > 1e5 * s[-1].norm().item()  # the reading it replaces
    assert torch.allclose(m.output_tangent_jvp(x, 2 * e + s, None, None)[0], 3 * xi, atol=1e-12)
    dx = _tangent(m, x, seed + 1, k=3)
    de = torch.randn(dx.shape, generator=_gen(seed + 6), dtype=x.dtype)

    def read(a, b):
        return m.output_tangent_jvp(a, b, None, None)[0]

    _, d = m.output_tangent_jvp(x, e, dx, de)
    assert torch.allclose(d, _frames_vs_jacobian(read, (x, e), (dx, de)), atol=1e-9)
    assert torch.allclose(m.output_tangent_jvp(x, e, dx, None)[1],
                          _frames_vs_jacobian(read, (x, e), (dx, None)), atol=1e-9)
    assert torch.allclose(m.output_tangent_jvp(x, e, None, de)[1],
                          _frames_vs_jacobian(read, (x, e), (None, de)), atol=1e-9)
