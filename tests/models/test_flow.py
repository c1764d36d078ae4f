"""psi, its inverses, and the exact pullback of the discrete map (float64, several seeds)."""

import pytest
import torch
from torch.func import jvp

from models import RSDS, EuclideanFlow
from models import flow as F
from models.manifolds import SPD, Euclidean, Product, Sphere

MANIFOLDS = {
    "S2": (Sphere(2), [0.0, 0.0, 1.0]),
    "R3": (Euclidean(3), [0.1, -0.2, 0.3]),
    "R3xS3": (Product(Euclidean(3), Sphere(3)), [0.4, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0]),
    # the network's output read in the affine-orthonormal frame (SPD.output_tangent_jvp)
    "SPD2": (SPD(2), [1.0, 0.0, 0.0, 1.0]),
}
SEEDS = [0, 1, 2]
INVERSE_ATOL = 1e-6
PULLBACK_RTOL = 1e-5  # against central differences with step 1e-6


def _model(name, seed, **hyper):
    m, a = MANIFOLDS[name]
    return RSDS(m, torch.tensor(a, dtype=torch.float64), hyper, seed=seed)


def _starts(model, n, seed):
    g = torch.Generator().manual_seed(seed)
    return model.manifold.random_uniform(n, generator=g, center=model.attractor, radius=1.0)


def fd_jacobian_tangent(model, x, eps=1e-6):
    """Matrix (N, d, d) of D psi in tangent bases, by central differences of the discrete psi
    along on-manifold curves Exp_x(+-eps e_a), read back through Log_y."""
    m = model.manifold
    ex = m.tangent_basis(x)
    with torch.no_grad():
        y = model.psi(x)
        fy = m.tangent_basis(y)
        cols = []
        for a in range(m.dim):
            e = ex[:, a]
            dp = m.logmap(y, model.psi(m.expmap(x, eps * e)))
            dm = m.logmap(y, model.psi(m.expmap(x, -eps * e)))
            cols.append(((dp - dm) / (2 * eps)))
    jac = torch.stack(cols, -1)  # (N, n, d): ambient images of e_a
    return ex, fy, fy @ jac


def assert_pullback_matches_fd(model, x):
    ex, fy, mat = fd_jacobian_tangent(model, x)
    with torch.no_grad():
        pb = model.pullback(x)  # (N, n, n) maps T_y -> T_x
    # in bases: E_x^T-coordinates of pb applied to f_b must equal inv(mat)
    got = ex @ pb @ fy.transpose(-1, -2)
    want = torch.linalg.inv(mat)
    err = ((got - want).norm(dim=(-1, -2)) / want.norm(dim=(-1, -2))).max().item()
    assert err < PULLBACK_RTOL, f"relative pullback error {err:.3g}"
    return torch.linalg.cond(mat).max().item()


# SPD's torch path is the slow one (a fixed-point inverse per step): one seed, 8 points
@pytest.mark.parametrize("name, seed", [(n, s) for n in MANIFOLDS for s in SEEDS
                                        if n != "SPD2" or s == 0])
def test_exact_inverse(name, seed):
    model = _model(name, seed)
    x = _starts(model, 8 if name == "SPD2" else 64, seed)
    with torch.no_grad():
        y = model.psi(x)
        assert (model.inverse(y) - x).abs().max() < INVERSE_ATOL
        assert (model.psi(model.inverse(x)) - x).abs().max() < INVERSE_ATOL


def test_exact_inverse_rk4():
    model = _model("S2", 0, solver="rk4")
    x = _starts(model, 32, 0)
    with torch.no_grad():
        assert (model.inverse(model.psi(x)) - x).abs().max() < INVERSE_ATOL


@pytest.mark.parametrize("name", list(MANIFOLDS))
def test_reversed_time_inverse_is_first_order(name):
    """The paper's reversed-time inverse has a global error O(h): it halves with h, and at the
    default h = 1/32 it is below 2 * h * sup|f| (f = the flow's vector field)."""
    errs = []
    for steps in (8, 16):
        model = _model(name, 0, steps_per_chart=steps)
        x = _starts(model, 64, 0)
        with torch.no_grad():
            errs.append((model.inverse(model.psi(x), exact=False) - x).norm(dim=-1).max().item())
    assert 1.6 < errs[0] / errs[1] < 2.4, errs
    model = _model(name, 0)
    x = _starts(model, 64, 0)
    with torch.no_grad():
        eta = model.eta.function()
        f = model.manifold.output_tangent_jvp(x, eta(x, 0.0, None)[0], None, None)[0]
        fmax = f.norm(dim=-1).max().item()
    assert errs[0] < 2 * (1 / 32) * max(fmax, 1.0)


@pytest.mark.parametrize("name", list(MANIFOLDS))
@pytest.mark.parametrize("seed", SEEDS)
def test_pullback_is_inverse_of_fd_jacobian_untrained(name, seed):
    model = _model(name, seed)
    assert_pullback_matches_fd(model, _starts(model, 32, seed))


def test_pullback_is_inverse_of_fd_jacobian_trained(trained_gshape, gshape_demos):
    """On a trained model (badly conditioned Jacobian) the pullback is still the exact inverse
    differential of the discrete psi: at the demonstrations and at uniform starts."""
    model = trained_gshape
    x = torch.cat([gshape_demos[0][0][::50], _starts(model, 64, 3)])
    cond = assert_pullback_matches_fd(model, x)
    assert cond > 2.0  # the check is on a non-trivial map


def test_pullback_equals_constrained_pullback_on_s2(trained_gshape):
    for model in (_model("S2", 1), trained_gshape):
        x = _starts(model, 64, 1)
        with torch.no_grad():
            general = model.pullback(x)
            constrained = model.constrained_pullback(x)
            y = model.psi(x)
            v = model.manifold.proju(y, torch.randn(y.shape, dtype=y.dtype,
                                                    generator=torch.Generator().manual_seed(0)))
        a = (general @ v.unsqueeze(-1)).squeeze(-1)
        b = (constrained @ v.unsqueeze(-1)).squeeze(-1)
        assert torch.allclose(a, b, atol=1e-8 * (1 + a.abs().max()))


@pytest.mark.parametrize("name", list(MANIFOLDS))
def test_frames_equal_autograd_jvp(name):
    """The hand-propagated differential of psi equals forward-mode autodiff of the same map."""
    model = _model(name, 0)
    x = _starts(model, 8, 0)
    m, eta = model.manifold, model.eta.function()
    kw = dict(n_charts=4, steps_per_chart=8, solver="euler")
    ex = m.tangent_basis(x)
    with torch.no_grad():
        _, frames = F.integrate(m, eta, x, ex, **kw)
        for a in range(m.dim):
            ref = jvp(lambda z: F.integrate(m, eta, z, None, **kw)[0], (x,), (ex[:, a],))[1]
            assert torch.allclose(frames[:, a], ref, atol=1e-10)


@pytest.mark.parametrize("name", ["S2", "R3xS3"])
def test_gradcheck_through_one_chart(name):
    """Reverse-mode gradients through one chart (values and frames) against finite differences,
    with respect to the start point and a weight matrix."""
    model = _model(name, 0, steps_per_chart=3, width=6)  # small: gradcheck is O(#inputs)
    m = model.manifold
    x = _starts(model, 2, 0).requires_grad_(True)
    w0 = model.eta.weights[1].detach().clone().requires_grad_(True)
    bs = [b.detach() for b in model.eta.biases]
    ws = [w.detach() for w in model.eta.weights]
    frame = m.tangent_basis(x.detach())  # fixed input frame (the basis itself is not smooth)

    def chart(x, w1):
        weights = [ws[0], w1] + ws[2:]

        def eta(z, t, dz):
            return F.mlp_jvp(weights, bs, z, t, dz)

        z, dz = F.integrate(m, eta, x, frame, n_charts=1,
                            steps_per_chart=3)
        return z, dz

    assert torch.autograd.gradcheck(chart, (x, w0), eps=1e-6, atol=1e-5)


def test_steps_invertible_check():
    for name in MANIFOLDS:
        model = _model(name, 0)
        lip = model.max_step_lipschitz(_starts(model, 64, 0))
        assert (lip < 1).all() and (lip > 0).all()


def test_euclidean_flow_pullback_is_jacobian_inverse():
    m, a = MANIFOLDS["S2"]
    model = EuclideanFlow(m, torch.tensor(a, dtype=torch.float64))
    x = _starts(model, 16, 0)
    with torch.no_grad():
        jac = model.jacobian(x)
        assert torch.allclose(model.pullback(x), torch.linalg.inv(jac), atol=1e-9)
        assert (model.inverse(model.psi(x)) - x).abs().max() < INVERSE_ATOL


# --- the flow's scale (EtaMLP(scale=s): eta = s MLP((z - c) / s, t)) ---------------------------
def test_scaled_eta_is_the_folded_mlp_of_the_plain_one():
    """The folded first and last layers compute s MLP((z - c) / s, t) with the plain weights,
    and its frame derivative (what psi's exact differential is built from)."""
    g = torch.Generator().manual_seed(0)
    c = torch.tensor([0.3, -0.1, 0.8], dtype=torch.float64)
    eta = F.EtaMLP(3, 16, 2, 2.0, generator=g, scale=0.25, centre=c)
    plain_ws, plain_bs = eta.effective_weights(), list(eta.biases)
    z = torch.randn(5, 3, generator=g, dtype=torch.float64)
    dz = torch.randn(5, 2, 3, generator=g, dtype=torch.float64)
    e, de = eta.function()(z, 0.4, dz)
    want, dwant = F.mlp_jvp(plain_ws, plain_bs, (z - c) / 0.25, 0.4, dz / 0.25)
    assert torch.allclose(e, 0.25 * want, atol=1e-14)
    assert torch.allclose(de, 0.25 * dwant, atol=1e-13)


def test_flow_scale_makes_psi_equivariant_to_the_size_of_the_data():
    """On R^n, data c times as large with a flow scale c times as large give psi_c(c x) =
    c psi(x) (same weights): the network sees the data at the same size whatever their unit,
    so a shape learns alike at any size."""
    a = torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64)
    small = RSDS(Euclidean(3), a, {"flow_scale": 0.2}, seed=3)
    large = RSDS(Euclidean(3), 7.0 * a, {"flow_scale": 1.4}, seed=3)
    x = _starts(small, 16, 1)
    with torch.no_grad():
        assert torch.allclose(large.psi(7.0 * x), 7.0 * small.psi(x), atol=1e-12)
        # velocities: the unit direction is the same, the magnitude is the model's own
        u_small = small.velocity(x) / small.velocity(x).norm(dim=-1, keepdim=True)
        u_large = large.velocity(7.0 * x) / large.velocity(7.0 * x).norm(dim=-1, keepdim=True)
    assert torch.allclose(u_small, u_large, atol=1e-10)


@pytest.mark.parametrize("name", ["S2", "R3xS3", "SPD2"])
def test_scaled_flow_keeps_the_exact_inverse_and_pullback(name):
    model = _model(name, 0, flow_scale=0.3)
    x = _starts(model, 8 if name == "SPD2" else 32, 0)
    with torch.no_grad():
        assert (model.inverse(model.psi(x)) - x).abs().max() < INVERSE_ATOL
    assert_pullback_matches_fd(model, x)
    assert (model.max_step_lipschitz(x) < 1).all()
