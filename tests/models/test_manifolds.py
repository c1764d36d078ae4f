"""Property tests for the manifolds: one parametrised case per manifold, float64, several seeds."""

import math

import pytest
import torch
from torch.func import jvp

from models.manifolds import Euclidean, Product, Sphere, manifold_from_spec

MANIFOLDS = {
    "R3": Euclidean(3),
    "S2": Sphere(2),
    "S3": Sphere(3),
    "R3xS3": Product(Euclidean(3), Sphere(3)),
    "R2xS2xS1": Product(Euclidean(2), Sphere(2), Sphere(1)),
}
SEEDS = [0, 1, 2]
ATOL = 1e-10


@pytest.fixture(params=list(MANIFOLDS), ids=list(MANIFOLDS))
def manifold(request):
    return MANIFOLDS[request.param]


def _points(m, n, seed):
    g = torch.Generator().manual_seed(seed)
    return m.random_uniform(n, generator=g, radius=2.0)


def _tangent(m, x, seed, scale=1.0):
    g = torch.Generator().manual_seed(seed + 100)
    return scale * m.proju(x, torch.randn(x.shape, generator=g, dtype=x.dtype))


@pytest.mark.parametrize("seed", SEEDS)
def test_exp_log_dist_proju(manifold, seed):
    m = manifold
    x, y = _points(m, 64, seed), _points(m, 64, seed + 7)
    assert m.check_point(x) is None
    u = m.logmap(x, y)
    assert torch.allclose(m.expmap(x, u), y, atol=1e-9)
    assert m.logmap(x, x).abs().max() < ATOL
    assert torch.allclose(m.dist(x, y), u.norm(dim=-1), atol=ATOL)
    v = torch.randn(x.shape, dtype=x.dtype, generator=torch.Generator().manual_seed(seed))
    pv = m.proju(x, v)
    assert torch.allclose(m.proju(x, pv), pv, atol=ATOL)
    assert m.check_tangent(x, pv, atol=1e-12) is None
    assert m.check_tangent(x, u, atol=1e-12) is None
    # dist(x, Exp_x(v)) = |v| inside the injectivity radius
    w = _tangent(m, x, seed, 1.0)
    w = w * (1.0 / w.norm(dim=-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
    assert torch.allclose(m.dist(x, m.expmap(x, w)), w.norm(dim=-1), atol=1e-9)
    # a batch equals its items one by one
    for i in range(3):
        assert torch.allclose(m.logmap(x[i], y[i]), u[i], atol=ATOL)
    # parallel transport lands in T_y and keeps the norm
    t = m.transp(x, m.expmap(x, w), pv)
    assert m.check_tangent(m.expmap(x, w), t, atol=1e-9) is None
    assert torch.allclose(t.norm(dim=-1), pv.norm(dim=-1), atol=1e-9)


def test_spec_roundtrip_and_names(manifold):
    assert manifold_from_spec(manifold.spec()) == manifold
    assert str(MANIFOLDS["R3xS3"]) == "R3xS3" and MANIFOLDS["R3xS3"].ambient_dim == 7
    assert MANIFOLDS["R3xS3"].dim == 6 and str(Sphere(2)) == "S2"


@pytest.mark.parametrize("spec", [None, 3, {}, {"type": "torus"}, {"type": "sphere"},
                                  {"type": "sphere", "dim": 0}, {"type": "sphere", "dim": True},
                                  {"type": "euclidean", "dim": 3, "extra": 1},
                                  {"type": "product", "factors": []},
                                  {"type": "product", "factors": [{"type": "x"}]}])
def test_bad_specs_raise_with_reason(spec):
    with pytest.raises(ValueError, match=r"\w"):
        manifold_from_spec(spec)


def test_check_point_reasons():
    s = Sphere(2)
    assert "coordinates" in s.check_point(torch.zeros(4, 4))
    assert "differs from 1" in s.check_point(torch.ones(4, 3))
    assert "non-finite" in s.check_point(torch.full((1, 3), math.nan))
    with pytest.raises(ValueError, match="not a point"):
        s.assert_point(torch.ones(1, 3))


@pytest.mark.parametrize("seed", SEEDS)
def test_tangent_basis_orthonormal(manifold, seed):
    x = _points(manifold, 32, seed)
    e = manifold.tangent_basis(x)
    assert e.shape == (32, manifold.dim, manifold.ambient_dim)
    eye = torch.eye(manifold.dim, dtype=x.dtype)
    assert torch.allclose(e @ e.transpose(-1, -2), eye.expand(32, -1, -1), atol=ATOL)
    assert torch.allclose(manifold.proju(x.unsqueeze(-2), e), e, atol=ATOL)


def test_safe_at_zero_distance_and_cut_locus():
    """No NaN values or gradients at x == y, at Exp_x(0), and at the antipode."""
    s = Sphere(2)
    x = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64,
                     requires_grad=True)
    y = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)
    u = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    out = s.logmap(x, y).sum() + s.dist(x, y).sum() + s.expmap(x, u).sum() \
        + s.transp(x, y, u).sum() + s.chart_velocity(x, u, y).sum()
    gx, gu = torch.autograd.grad(out, (x, u))
    assert torch.isfinite(gx).all() and torch.isfinite(gu).all()
    assert torch.allclose(s.dist(x, y), torch.tensor([0.0, math.pi], dtype=torch.float64))
    assert torch.allclose(s.logmap(x, y).norm(dim=-1), torch.tensor([0.0, math.pi],
                                                                     dtype=torch.float64))
    # near (not at) the antipode Log still has length ~pi and is finite
    y2 = s.projx(torch.tensor([[-1.0, 1e-9, 0.0]], dtype=torch.float64))
    assert abs(s.logmap(x[1:].detach(), y2).norm() - s.dist(x[1:].detach(), y2)) < 1e-6
    for m in MANIFOLDS.values():
        z = _points(m, 4, 0).requires_grad_(True)
        (m.dist(z, z).sum() + m.logmap(z, z).sum()).backward()
        assert torch.isfinite(z.grad).all()


@pytest.mark.parametrize("seed", SEEDS)
def test_differentials_match_autograd(manifold, seed):
    """expmap_jvp / chart_velocity_jvp / proju_jvp are the exact derivatives (vs torch.func.jvp)."""
    m = manifold
    x = _points(m, 16, seed)
    w = _tangent(m, x, seed, 0.4)
    z = m.expmap(x, w)
    xi = _tangent(m, z, seed + 1, 1.0)
    dx, dw, dxi = (torch.randn(16, m.ambient_dim, dtype=x.dtype,
                               generator=torch.Generator().manual_seed(seed + k)) for k in range(3))
    for small in (1.0, 1e-4, 0.0):  # also the series branch and w = 0 exactly
        ws = w * small
        ref = jvp(m.expmap, (x, ws), (dx, dw))[1]
        got = m.expmap_jvp(x, ws, dx.unsqueeze(-2), dw.unsqueeze(-2))[1].squeeze(-2)
        assert torch.allclose(got, ref, atol=1e-9)
        ref = jvp(m.chart_velocity, (x, ws, xi), (dx, dw, dxi))[1]
        got = m.chart_velocity_jvp(x, ws, xi, dx.unsqueeze(-2), dw.unsqueeze(-2),
                                   dxi.unsqueeze(-2))[1].squeeze(-2)
        assert torch.allclose(got, ref, atol=1e-8), (small, (got - ref).abs().max())
    ref = jvp(m.proju, (x, xi), (dx, dxi))[1]
    got = m.proju_jvp(x, xi, dx.unsqueeze(-2), dxi.unsqueeze(-2))[1].squeeze(-2)
    assert torch.allclose(got, ref, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_dlog_inverts_dexp(manifold, seed):
    """D Log_x at Exp_x(u) is the inverse of D Exp_x at u (both on tangent spaces), and
    dlog matches a finite difference of logmap."""
    m = manifold
    x = _points(m, 16, seed)
    u = _tangent(m, x, seed, 0.7)
    v = _tangent(m, x, seed + 3, 1.0)
    y = m.expmap(x, u)
    assert torch.allclose(m.dlog(x, y, m.dexp(x, u, v)), v, atol=1e-9)
    xi = _tangent(m, y, seed + 5, 1.0)
    eps = 1e-6
    fd = (m.logmap(x, m.expmap(y, eps * xi)) - m.logmap(x, m.expmap(y, -eps * xi))) / (2 * eps)
    assert torch.allclose(m.dlog(x, y, xi), fd, atol=1e-7)
