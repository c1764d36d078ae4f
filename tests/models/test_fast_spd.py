"""The fast path (models.fast) on SPD(n): the training path's velocity to 1e-9.

SPD(2) by its closed forms (``_spd_kernels``): RSDS (Euler and RK4), EuclideanFlow plain and
projected, RSDS.geodesic and a product with an SPD factor, with weights of trained scale
(``test_fast.trained_looking``), at the goal I (R-LASA's 100 I scaled to a unit goal, as the
study loads it) and at 100 I itself.  States: uniform in the geodesic ball of radius 1.5 around
the goal (the study's start distribution) and of radius 4 (far), matrices with a repeated
eigenvalue (c I, c != 1) and nearly repeated ones (gaps 1e-12 .. 1e-2 across both series
thresholds), states 1e-10 .. 1e-1 from the goal, and the goal itself.  SPD(1) and SPD(3) by
the general kernels (``_spdn_kernels``: eigh and the divided differences of exp), the same
models and states, and their divided differences against an independent reference.
"""

import math

import numpy as np
import pytest
import torch
from test_fast import VELOCITY_ATOL, assert_agrees, trained_looking

from models import RSDS, EuclideanFlow
from models.fast import compile_field
from models.manifolds import SPD, Euclidean, Product

SPD2 = SPD(2)
GOAL = [1.0, 0.0, 0.0, 1.0]  # R-LASA's goal 100 I, scaled to a unit goal (load_rlasa)


def _eye(n: int, scale: float = 1.0) -> list:
    return (scale * np.eye(n)).ravel().tolist()


def _rotated(lam: np.ndarray, rng) -> np.ndarray:
    """Q diag(lam) Q^T for random orthogonal Q, one per row of lam (N, n): (N, n^2)."""
    n = lam.shape[1]
    q = np.linalg.qr(rng.normal(size=(lam.shape[0], n, n)))[0]
    return (q * lam[:, None, :] @ q.transpose(0, 2, 1)).reshape(-1, n * n)


def spd_states(goal, seed: int, n_uniform: int = 2000, n_far: int = 200) -> np.ndarray:
    """The states of the module docstring, the goal last (``assert_agrees`` checks it is 0)."""
    n = math.isqrt(len(goal))
    m = SPD(n)
    g = torch.Generator().manual_seed(seed)
    att = torch.as_tensor(goal, dtype=torch.float64)
    scale = float(att[0])  # the goals here are multiples of I
    near_ball = m.random_uniform(n_uniform, generator=g, center=att, radius=1.5).numpy()
    far = m.random_uniform(n_far, generator=g, center=att, radius=4.0).numpy()
    repeated = np.array([_eye(n, scale * c) for c in (0.05, 0.5, 0.9, 0.999, 1.001, 3.0)])
    gaps = np.logspace(-12, -2, 21)
    rng = np.random.default_rng(seed)
    lam = np.ones((21, n))
    lam[:, 0] += gaps
    nearly = scale * _rotated(lam * rng.uniform(0.3, 3.0, (21, 1)), rng)
    radii = torch.logspace(-10, -1, 40, dtype=torch.float64).unsqueeze(-1)
    dirs = m.proju(att.expand(40, -1), torch.randn(40, n * n, generator=g, dtype=torch.float64))
    near_goal = m.expmap(att.expand(40, -1), radii * dirs / dirs.norm(dim=-1, keepdim=True))
    return np.concatenate([near_ball, far, repeated, nearly, near_goal.numpy(), [goal]])


def assert_symmetric(v: np.ndarray, cols=slice(0, 4)):
    k = v[:, cols].shape[1]
    n = math.isqrt(k)
    mats = v[:, cols].reshape(-1, n, n)
    assert np.array_equal(mats, mats.transpose(0, 2, 1)), "tangent velocities are symmetric"


CASES = [
    ("rsds-euler", lambda: RSDS(SPD2, GOAL, {"width": 32, "speed": 0.7}, seed=1)),
    ("rsds-euler-uncapped", lambda: RSDS(SPD2, GOAL, {"width": 16, "layer_lipschitz": None},
                                         seed=2)),
    ("rsds-rk4", lambda: RSDS(SPD2, GOAL, {"width": 16, "solver": "rk4", "n_charts": 2},
                              seed=3)),
    ("euclidean_flow", lambda: EuclideanFlow(SPD2, GOAL, {"width": 32}, seed=4)),
    ("projected_euclidean_flow", lambda: EuclideanFlow(SPD2, GOAL, {"width": 32},
                                                       projected=True, seed=5)),
]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name,build", CASES, ids=[c[0] for c in CASES])
def test_spd_fast_path_agrees_with_training_path(name, build):
    model = trained_looking(build(), seed=len(name))
    n_uniform = 500 if "rk4" in name else 2000
    x = spd_states(GOAL, seed=7, n_uniform=n_uniform)
    _, v = assert_agrees(model, x)
    if name != "euclidean_flow":  # the unprojected baseline is an ambient velocity
        assert_symmetric(v)


@pytest.mark.timeout(120)
def test_spd_fast_path_at_the_unscaled_goal():
    """R-LASA's goal as recorded, 100 I (coordinates ~100, the network's inputs saturated)."""
    goal = [100.0, 0.0, 0.0, 100.0]
    model = trained_looking(RSDS(SPD2, goal, {"width": 16}, seed=17), seed=18)
    _, v = assert_agrees(model, spd_states(goal, seed=19, n_uniform=500))
    assert_symmetric(v)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("goal", [GOAL, [100.0, 0.0, 0.0, 100.0]], ids=["I", "100I"])
def test_spd_geodesic_model(goal):
    """psi = identity: Log, dist and the goal factor alone, also at the unscaled 100 I."""
    model = RSDS.geodesic(SPD2, goal, speed=0.25, goal_radius=0.1)
    x = spd_states(goal, seed=8)
    _, v = assert_agrees(model, x)
    assert_symmetric(v)
    far = np.linalg.norm(v[:2000], axis=1)  # ambient norm of a unit-affine-speed field
    assert np.isfinite(far).all() and (far > 0).all()


@pytest.mark.timeout(120)
def test_product_with_an_spd_factor():
    """R^2 x SPD(2): the SPD factor's coordinates from offset 2, distance root-sum-square."""
    m = Product(Euclidean(2), SPD2)
    att = [0.3, -0.2, *GOAL]
    model = trained_looking(RSDS(m, att, {"width": 16}, seed=9), seed=10)
    xs = spd_states(GOAL, seed=11, n_uniform=500)
    rng = np.random.default_rng(12)
    pos = att[:2] + rng.uniform(-1, 1, (xs.shape[0], 2))
    pos[-1] = att[:2]
    _, v = assert_agrees(model, np.concatenate([pos, xs], axis=1))
    assert_symmetric(v, slice(2, 6))


@pytest.mark.timeout(120)
def test_spd_batches_equal_their_states_one_by_one():
    """A batch, its states one at a time and the batch over two threads: bit for bit."""
    model = trained_looking(RSDS(SPD2, GOAL, {"width": 16}, seed=13), seed=14)
    fast = compile_field(model)
    x = spd_states(GOAL, seed=15, n_uniform=300)
    batch = fast.velocity(x)
    one = np.concatenate([fast.velocity(x[i:i + 1]) for i in range(x.shape[0])])
    assert np.array_equal(batch, one)
    assert np.array_equal(fast.velocity(x, threads=2), batch)
    with torch.no_grad():
        ref = model.velocity(torch.from_numpy(x)).numpy()
    assert np.abs(batch - ref).max() <= VELOCITY_ATOL


SPDN_CASES = [
    ("rsds-euler", lambda m, g: RSDS(m, g, {"width": 16}, seed=1)),
    ("rsds-rk4", lambda m, g: RSDS(m, g, {"width": 16, "solver": "rk4", "n_charts": 2}, seed=3)),
    ("euclidean_flow", lambda m, g: EuclideanFlow(m, g, {"width": 16}, seed=4)),
    ("projected_euclidean_flow", lambda m, g: EuclideanFlow(m, g, {"width": 16},
                                                            projected=True, seed=5)),
    ("geodesic", lambda m, g: RSDS.geodesic(m, g, speed=0.25, goal_radius=0.1)),
]


@pytest.mark.timeout(600)
@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("name,build", SPDN_CASES, ids=[c[0] for c in SPDN_CASES])
def test_spd_n_fast_path_agrees_with_training_path(n, name, build):
    """SPD(1) and SPD(3) through the general kernels; the geodesic field on SPD(3) also at
    100 I.  (Random weights at inputs ~100 are not invertible on SPD(3): a step Lipschitz
    constant of 2.6 and D psi singular, where the direction's sign is rounding on both paths;
    the flow at 100 I is tested on SPD(2) above.)"""
    goals = [_eye(n)] + ([_eye(n, 100.0)] if n == 3 and name == "geodesic" else [])
    for goal in goals:
        model = build(SPD(n), goal)
        if name != "geodesic":
            model = trained_looking(model, seed=len(name) + n)
        _, v = assert_agrees(model, spd_states(goal, seed=n, n_uniform=150, n_far=30))
        if name != "euclidean_flow":
            assert_symmetric(v, slice(0, n * n))


@pytest.mark.timeout(300)
def test_product_with_an_spd3_factor():
    """R^1 x SPD(3): the factor from offset 1 in every kernel, the cache row wide enough."""
    m = Product(Euclidean(1), SPD(3))
    att = [0.2, *_eye(3)]
    model = trained_looking(RSDS(m, att, {"width": 16}, seed=21), seed=22)
    xs = spd_states(_eye(3), seed=23, n_uniform=100, n_far=20)
    pos = np.random.default_rng(24).uniform(-1, 1, (xs.shape[0], 1)) + att[0]
    pos[-1] = att[0]
    _, v = assert_agrees(model, np.concatenate([pos, xs], axis=1))
    assert_symmetric(v, slice(1, 10))


def test_exp_divided_differences_match_an_independent_reference():
    """exp[x, y] and exp[x, y, z] of ``_spdn_kernels`` against the (0, 1) and (0, 2) entries of
    the exponential of the bidiagonal matrix with x, y, z on its diagonal and ones above it,
    with gaps from 0 across the series thresholds to 3."""
    from models.fast import _spdn_kernels as spdn

    rng = np.random.default_rng(25)
    for gap in [0.0, *np.logspace(-12, 0.5, 30)]:
        for _ in range(4):
            x = rng.uniform(-3, 3)
            y, z = x + gap * rng.uniform(-1, 1), x + gap * rng.uniform(-1, 1)
            b = torch.tensor([[x, 1.0, 0.0], [0.0, y, 1.0], [0.0, 0.0, z]], dtype=torch.float64)
            e = torch.linalg.matrix_exp(b)
            for got, want in ((spdn.exp_dd1(x, y), e[0, 1]), (spdn.exp_dd2(x, y, z), e[0, 2]),
                              (spdn.exp_dd2(z, x, y), e[0, 2]), (spdn.exp_dd2(y, z, x), e[0, 2])):
                assert got == pytest.approx(float(want), rel=1e-13), (gap, x, y, z)


def test_normalise_into_checks_spd_states_as_the_manifold_does():
    """Symmetric within atol (relative to the entries) and positive definite: accepted and
    symmetrised; otherwise the first bad row, as ``SPD.check_point`` would refuse it."""
    fast = compile_field(RSDS.geodesic(SPD2, GOAL))
    x = spd_states(GOAL, seed=16, n_uniform=20)
    x[3, 1] += 0.5e-4  # float32-like asymmetry: accepted
    out = np.empty_like(x)
    assert fast.normalise_into(x, 1e-4, out) == -1
    assert_symmetric(out)
    want = SPD2.projx(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-15)
    for row, value in ((4, [1.0, 2.0, 2.0, 1.0]),  # eigenvalues 3 and -1
                       (2, [1.0, 0.3, 0.1, 1.0]),  # not symmetric
                       (5, [0.0, 0.0, 0.0, 0.0]), (6, [1.0, 0.0, 0.0, 1e-13]),
                       (1, [-1.0, 0.0, 0.0, -1.0]), (7, [1.0, 0.0, 0.0, np.nan])):
        bad = x.copy()
        bad[row] = value
        assert fast.normalise_into(bad, 1e-4, out) == row
        assert SPD2.check_point(torch.from_numpy(bad[row:row + 1])) is not None


def _sym_frames(gen, n: int, k: int) -> torch.Tensor:
    return SPD2.proju(None, torch.randn(n, k, 4, generator=gen, dtype=torch.float64))


@pytest.mark.timeout(120)
def test_spd_kernels_match_the_manifolds_verbs():
    """Each SPD kernel against its torch verb, per state with frames of 3 directions: the
    chart map Exp_C(W), the chart velocity D Log_C(Exp_C(W))[xi], the output tangent
    G sym(E) G^T, Log and dist; W from 0 (the chart's start, B = 0) to across the series
    threshold of e^A's coefficients."""
    from models.fast import _spd_kernels as spd

    gen = torch.Generator().manual_seed(20)
    n = 40
    c = SPD2.random_uniform(n, generator=gen, center=torch.tensor(GOAL, dtype=torch.float64),
                            radius=2.0)
    w = SPD2.proju(c, torch.randn(n, 4, generator=gen, dtype=torch.float64))
    w = w * torch.logspace(-8, 0.5, n, dtype=torch.float64).unsqueeze(-1)
    w[0] = 0.0
    xi = SPD2.proju(c, torch.randn(n, 4, generator=gen, dtype=torch.float64))
    e = torch.randn(n, 4, generator=gen, dtype=torch.float64)  # a network output: not symmetric
    dc, dw, dxi = (_sym_frames(gen, n, 3) for _ in range(3))
    de = torch.randn(n, 3, 4, generator=gen, dtype=torch.float64)
    y = SPD2.random_uniform(n, generator=gen, center=c[0], radius=2.0)
    z_ref, dz_ref, cache_ref = SPD2.chart_map_jvp(c, w, dc, dw)
    f_ref, df_ref = SPD2.chart_velocity_jvp(c, w, xi, dc, dw, dxi, cache=cache_ref)
    o_ref, do_ref = SPD2.output_tangent_jvp(c, e, dc, de)
    log_ref, dist_ref = SPD2.logmap(c, y), SPD2.dist(c, y)
    cache = np.zeros((1, spd.SPD_CACHE))
    for i in range(n):
        ci, wi, dci, dwi = (t[i].numpy().copy() for t in (c, w, dc, dw))
        z, dz = np.empty(4), np.empty((3, 4))
        spd.expmap_jvp(0, ci, wi, dci, dwi, z, dz, cache, 0)
        f, df = xi[i].numpy().copy(), dxi[i].numpy().copy()
        spd.chart_velocity_jvp(0, wi, f, dci, dwi, df, cache, 0)
        o, do = e[i].numpy().copy(), de[i].numpy().copy()
        spd.output_tangent_jvp(0, ci, o, dci, do)
        lg = np.empty(4)
        spd.logmap(0, ci, y[i].numpy(), lg)
        for got, want in ((z, z_ref), (dz, dz_ref), (f, f_ref), (df, df_ref), (o, o_ref),
                          (do, do_ref), (lg, log_ref)):
            want = want[i].numpy()
            assert np.abs(got - want).max() <= 1e-12 * max(1.0, np.abs(want).max()), (i, got,
                                                                                      want)
        assert spd.dist(0, ci, y[i].numpy()) == pytest.approx(float(dist_ref[i]), abs=1e-12)


def test_a_state_off_spd_is_nan_or_refused_as_on_the_torch_path():
    """Not positive definite: NaN velocities on both paths without a flow; with one, the fast
    path raises LinAlgError naming the row (as for a NaN state), the torch path gives NaN."""
    x = np.array([[1.0, 0.0, 0.0, 1.2], [1.0, 2.0, 2.0, 1.0]])  # row 1: eigenvalues 3, -1
    geo = RSDS.geodesic(SPD2, GOAL)
    v = compile_field(geo).velocity(x)
    assert np.isnan(v[1]).all() and np.isfinite(v[0]).all()
    model = RSDS(SPD2, GOAL, {"width": 8}, seed=0)
    with pytest.raises(np.linalg.LinAlgError, match="state 1: .*not positive definite"):
        compile_field(model).velocity(x)


def test_normalise_into_checks_spd3_states_as_the_manifold_does():
    m = SPD(3)
    fast = compile_field(RSDS.geodesic(m, _eye(3)))
    x = spd_states(_eye(3), seed=26, n_uniform=20, n_far=5)
    x[3, 1] += 0.5e-4  # float32-like asymmetry: accepted
    out = np.empty_like(x)
    assert fast.normalise_into(x, 1e-4, out) == -1
    assert_symmetric(out, slice(0, 9))
    np.testing.assert_allclose(out, m.projx(torch.from_numpy(x)).numpy(), rtol=0, atol=1e-15)
    indefinite = np.diag([1.0, 2.0, -0.5]).ravel()
    asymmetric = np.eye(3).ravel()
    asymmetric[5] = 0.3
    for row, value in ((4, indefinite), (2, asymmetric), (5, np.zeros(9)),
                       (6, np.diag([1.0, 1.0, 1e-13]).ravel()), (7, np.full(9, np.nan))):
        bad = x.copy()
        bad[row] = value
        assert fast.normalise_into(bad, 1e-4, out) == row
        if np.isfinite(value).all():
            assert m.check_point(torch.from_numpy(bad[row:row + 1])) is not None


@pytest.mark.timeout(300)
@pytest.mark.parametrize("n", [1, 3, 4])
def test_spd_n_kernels_match_the_manifolds_verbs(n):
    """``_spdn_kernels`` verb by verb against SPD(n)'s, frames of 3 directions: W from 0 (all
    eigenvalues equal) to chart steps of size 1, base points C I among them.  Relative to
    1e-10: at the largest steps the torch path's ``matrix_exp`` of block matrices is the less
    accurate one (against 50-digit arithmetic, 8e-9 relative where these kernels had 5e-15,
    on a chart coordinate with eigenvalues -19.6 .. 6.4)."""
    from models.fast import _spdn_kernels as spdn

    m, k = SPD(n), n * n
    gen = torch.Generator().manual_seed(27)
    count = 30
    c = m.random_uniform(count, generator=gen, center=torch.tensor(_eye(n)), radius=2.0)
    c[1] = torch.tensor(_eye(n, 2.5))
    w = m.proju(c, torch.randn(count, k, generator=gen, dtype=torch.float64))
    w = w * torch.logspace(-8, 0, count, dtype=torch.float64).unsqueeze(-1)
    w[0] = 0.0
    xi = m.proju(c, torch.randn(count, k, generator=gen, dtype=torch.float64))
    e = torch.randn(count, k, generator=gen, dtype=torch.float64)
    dc, dw, dxi = (m.proju(None, torch.randn(count, 3, k, generator=gen, dtype=torch.float64))
                   for _ in range(3))
    de = torch.randn(count, 3, k, generator=gen, dtype=torch.float64)
    y = m.random_uniform(count, generator=gen, center=c[0], radius=2.0)
    z_ref, dz_ref, cache_ref = m.chart_map_jvp(c, w, dc, dw)
    f_ref, df_ref = m.chart_velocity_jvp(c, w, xi, dc, dw, dxi, cache=cache_ref)
    o_ref, do_ref = m.output_tangent_jvp(c, e, dc, de)
    log_ref, dist_ref = m.logmap(c, y), m.dist(c, y)
    row = np.zeros(spdn.cache_width(n))
    for i in range(count):
        ci, wi, dci, dwi = (t[i].numpy().copy() for t in (c, w, dc, dw))
        z, dz = np.empty(k), np.empty((3, k))
        spdn.expmap_jvp(0, n, ci, wi, dci, dwi, z, dz, row)
        f, df = xi[i].numpy().copy(), dxi[i].numpy().copy()
        spdn.chart_velocity_jvp(0, n, wi, f, dci, dwi, df, row)
        o, do = e[i].numpy().copy(), de[i].numpy().copy()
        spdn.output_tangent_jvp(0, n, ci, o, dci, do)
        lg = np.empty(k)
        spdn.logmap(0, n, ci, y[i].numpy(), lg)
        for got, want in ((z, z_ref), (dz, dz_ref), (f, f_ref), (df, df_ref), (o, o_ref),
                          (do, do_ref), (lg, log_ref)):
            want = want[i].numpy()
            assert np.abs(got - want).max() <= 1e-10 * max(1.0, np.abs(want).max()), (i, got,
                                                                                      want)
        assert spdn.dist(0, n, ci, y[i].numpy()) == pytest.approx(float(dist_ref[i]), abs=1e-12)
