"""The fast inference path (models.fast) computes the training path's velocity.

Equality only (timing lives in bench/bench_inference.py): 10,000 states per model, uniform
on the manifold, plus states near and at the attractor, for RSDS on S^2, R^3 x S^3 and R^2,
the EuclideanFlow baselines (plain and projected), RSDS.geodesic, and the RK4 solver.
Weights are "trained-looking": larger than the initialisation (so the spectral-norm cap is
active), non-zero RBF weights, spread centres and widths.
"""

import math

import numpy as np
import pytest
import torch

from models import RSDS, EuclideanFlow
from models.fast import FastField, compile_field
from models.manifolds import Euclidean, Product, Sphere

VELOCITY_ATOL = 1e-9  # absolute, in the model's velocity units (speed ~ 1)
N_UNIFORM = 10_000

S2 = Sphere(2)
POSE = Product(Euclidean(3), Sphere(3))
R2 = Euclidean(2)
ATTRACTORS = {
    "S2": [0.0, 0.6, 0.8],
    "R3xS3": [0.3, -0.2, 0.5, 0.0, 0.0, 0.6, 0.8],
    "R2": [0.5, -0.3],
}
MANIFOLDS = {"S2": S2, "R3xS3": POSE, "R2": R2}


def trained_looking(model, seed: int, weight_scale: float = 3.0):
    """Random weights of trained scale: MLP x weight_scale (capped by layer_lipschitz), RBF
    centres spread over the data manifold, widths around 0.5, weights of either sign."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        if model.eta is not None:
            for w in model.eta.weights:
                w.mul_(weight_scale)
            for b in model.eta.biases:
                b.mul_(weight_scale)
        mag = model.magnitude
        k = mag.centers.shape[0]
        if k:
            att = model.attractor
            pts = model.manifold.random_uniform(k, generator=gen, center=att, radius=0.8)
            mag.centers.copy_(pts)
            mag.log_sigma.copy_(math.log(0.5) + 0.3 * torch.randn(k, generator=gen,
                                                                  dtype=torch.float64))
            mag.weights.copy_(1.5 * torch.randn(k, generator=gen, dtype=torch.float64))
    return model


def states(manifold, attractor, seed: int, n_uniform: int = N_UNIFORM) -> np.ndarray:
    """Uniform states (Euclidean factors in the cube attractor +- 1), states at distances
    1e-10 .. 1e-1 from the attractor, and the attractor itself (the model's, projected)."""
    gen = torch.Generator().manual_seed(seed)
    att = torch.as_tensor(attractor, dtype=torch.float64)
    uni = manifold.random_uniform(n_uniform, generator=gen, center=att, radius=1.0)
    radii = torch.logspace(-10, -1, 40, dtype=torch.float64).unsqueeze(-1)
    dirs = manifold.proju(att.expand(40, -1), torch.randn(40, att.shape[0], generator=gen,
                                                          dtype=torch.float64))
    near = manifold.expmap(att.expand(40, -1), radii * dirs / dirs.norm(dim=-1, keepdim=True))
    return torch.cat([uni, near, att.unsqueeze(0)]).numpy()


def assert_agrees(model, x: np.ndarray):
    fast = compile_field(model)
    v_fast = fast.velocity(x)
    with torch.no_grad():
        v_ref = model.velocity(torch.from_numpy(x)).numpy()
    assert v_fast.shape == v_ref.shape and v_fast.dtype == np.float64
    assert np.isfinite(v_fast).all()
    err = np.abs(v_fast - v_ref).max(axis=1)
    worst = int(err.argmax())
    assert err[worst] <= VELOCITY_ATOL, (
        f"{model.kind} on {model.manifold}: state {worst} {x[worst]} differs by "
        f"{err[worst]:.3g} (fast {v_fast[worst]}, training path {v_ref[worst]})")
    # at the attractor both are 0 up to rounding: Log_y(y) is ~1e-16 on a sphere, times the
    # goal factor tanh(r / goal_radius) ~ 1e-15; its direction is arbitrary on both paths
    assert np.abs(v_fast[-1]).max() <= 1e-12 and np.abs(v_ref[-1]).max() <= 1e-12
    return fast, v_fast


CASES = [
    # id, builder (weights then made trained-looking)
    ("rsds-S2-w32", lambda: RSDS(S2, ATTRACTORS["S2"], {"width": 32, "speed": 0.7}, seed=1)),
    # uncapped layers: max step Lipschitz ~0.6 (still invertible), cond(D psi) up to ~360
    ("rsds-S2-w32-uncapped", lambda: RSDS(S2, ATTRACTORS["S2"],
                                          {"width": 32, "layer_lipschitz": None}, seed=1)),
    ("rsds-R3xS3-w16", lambda: RSDS(POSE, ATTRACTORS["R3xS3"], {"width": 16, "speed": 0.7},
                                    seed=2)),
    ("rsds-R2-w32", lambda: RSDS(R2, ATTRACTORS["R2"], {"width": 32}, seed=3)),
    # a flow scale (what train sets: the data extent), folded into the first and last layers
    ("rsds-S2-w32-scaled", lambda: RSDS(S2, ATTRACTORS["S2"], {"width": 32, "flow_scale": 0.3},
                                        seed=8)),
    ("rsds-R3xS3-w16-scaled", lambda: RSDS(POSE, ATTRACTORS["R3xS3"],
                                           {"width": 16, "flow_scale": 0.4}, seed=9)),
    ("euclidean_flow-S2", lambda: EuclideanFlow(S2, ATTRACTORS["S2"], {"width": 32}, seed=4)),
    ("projected_euclidean_flow-S2",
     lambda: EuclideanFlow(S2, ATTRACTORS["S2"], {"width": 32}, projected=True, seed=5)),
    ("projected_euclidean_flow-R3xS3",
     lambda: EuclideanFlow(POSE, ATTRACTORS["R3xS3"], {"width": 16}, projected=True, seed=6)),
]


@pytest.mark.parametrize("name,build", CASES, ids=[c[0] for c in CASES])
def test_fast_path_agrees_with_training_path(name, build):
    model = trained_looking(build(), seed=len(name),
                            weight_scale=4.0 if name.endswith("uncapped") else 3.0)
    assert_agrees(model, states(model.manifold, model.attractor, seed=7))


@pytest.mark.parametrize("manifold_name", ["S2", "R3xS3"])
def test_fast_path_agrees_with_rk4(manifold_name):
    """RK4 chart steps (4 chart-field evaluations a step; fewer states, same checks)."""
    m, att = MANIFOLDS[manifold_name], ATTRACTORS[manifold_name]
    model = trained_looking(RSDS(m, att, {"width": 16, "solver": "rk4", "n_charts": 2},
                                 seed=8), seed=9)
    assert_agrees(model, states(m, model.attractor, seed=10, n_uniform=2000))


def test_fast_path_agrees_without_flow_and_without_centres():
    """flow=False with RBF centres, and n_centers=0 (constant magnitude) with a flow."""
    model = trained_looking(RSDS(POSE, ATTRACTORS["R3xS3"], {"flow": False}, seed=11), seed=12)
    assert_agrees(model, states(POSE, model.attractor, seed=13))
    model = trained_looking(RSDS(S2, ATTRACTORS["S2"], {"n_centers": 0, "hidden_layers": 1},
                                 seed=14), seed=15)
    assert_agrees(model, states(S2, model.attractor, seed=16, n_uniform=2000))


@pytest.mark.parametrize("manifold_name", ["S2", "R3xS3", "R2"])
def test_geodesic_model_and_its_cut_locus(manifold_name):
    """RSDS.geodesic (psi = identity), including the antipode of the attractor on spheres:
    both paths take Log's cut-locus fallback (pi times the first tangent basis vector)."""
    m, att = MANIFOLDS[manifold_name], ATTRACTORS[manifold_name]
    model = RSDS.geodesic(m, att, speed=0.25, goal_radius=0.1)
    x = states(m, model.attractor, seed=17)
    if manifold_name != "R2":
        anti = model.attractor.numpy().copy()
        anti[-4 if manifold_name == "R3xS3" else 0:] *= -1  # the sphere factor's antipode
        x = np.concatenate([anti[None], x])
    _, v = assert_agrees(model, x)
    if manifold_name != "R2":
        assert np.linalg.norm(v[0]) == pytest.approx(0.25, rel=1e-12)


def test_input_handling():
    model = RSDS.geodesic(S2, ATTRACTORS["S2"])
    fast = compile_field(model)
    x = states(S2, ATTRACTORS["S2"], seed=18, n_uniform=10)
    v32 = fast.velocity(x.astype(np.float32))
    assert v32.dtype == np.float32
    assert fast.velocity(x[:0]).shape == (0, 3)
    big = states(S2, model.attractor, seed=19, n_uniform=1000)
    assert np.array_equal(fast.velocity(big, threads=2), fast.velocity(big))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        fast.velocity(x[:, :2])
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        fast.velocity(x[0])


class _MyRSDS(RSDS):
    pass


class _MySphere(Sphere):
    pass


def test_unsupported_models_are_refused_clearly():
    with pytest.raises(ValueError, match="supports RSDS and EuclideanFlow"):
        compile_field(torch.nn.Linear(3, 3))
    with pytest.raises(ValueError, match="supports RSDS and EuclideanFlow"):
        compile_field(_MyRSDS(S2, ATTRACTORS["S2"], {"width": 4}))
    with pytest.raises(ValueError, match="does not support the manifold"):
        compile_field(RSDS(_MySphere(2), ATTRACTORS["S2"], {"width": 4}))
    model = RSDS(S2, ATTRACTORS["S2"], {"width": 4})
    model.hyper["solver"] = "midpoint"
    with pytest.raises(ValueError, match="does not support the solver 'midpoint'"):
        compile_field(model)
    assert isinstance(compile_field(RSDS(S2, ATTRACTORS["S2"], {"width": 4})), FastField)


def test_normalise_into_checks_and_projects_states_from_outside():
    pose = Product(Euclidean(3), Sphere(3))
    fast = compile_field(RSDS.geodesic(pose, [0.5, 0, 0.4, 1, 0, 0, 0]))
    rng = np.random.default_rng(23)
    x = np.concatenate([rng.normal(size=(6, 3)), rng.normal(size=(6, 4))], axis=1)
    x[:, 3:] /= np.linalg.norm(x[:, 3:], axis=1, keepdims=True)
    x[:, 3:] *= 1.0 + rng.uniform(-0.9e-4, 0.9e-4, size=(6, 1))  # float32-like drift: accepted
    wire = np.frombuffer(x.tobytes(), np.float64).reshape(x.shape)  # read-only, as decoded
    out = np.empty_like(x)
    assert fast.normalise_into(wire, 1e-4, out) == -1
    np.testing.assert_allclose(out[:, :3], x[:, :3], rtol=0, atol=0)
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:], axis=1), 1.0, rtol=0, atol=1e-15)
    unit = x[:, 3:] / np.linalg.norm(x[:, 3:], axis=1, keepdims=True)
    np.testing.assert_allclose(out[:, 3:], unit, rtol=0, atol=1e-15)
    for row, value, col in ((4, np.nan, 0), (2, np.inf, 5), (3, 1.01, 6)):
        bad = x.copy()
        bad[row, col] = value if col != 6 else bad[row, col] * value + 0.1
        assert fast.normalise_into(bad, 1e-4, out) == row
    with pytest.raises(ValueError, match=r"shape \(N, 7\)"):
        fast.normalise_into(x[0], 1e-4, out[0])
    with pytest.raises(ValueError, match=r"shape \(N, 7\)"):
        fast.normalise_into(x, 1e-4, out[:2])


def test_velocity_into_reuses_buffers_and_matches_velocity():
    model = trained_looking(RSDS(S2, ATTRACTORS["S2"], {"width": 8}), seed=24)
    fast = compile_field(model)
    x = states(S2, ATTRACTORS["S2"], seed=25, n_uniform=20)
    out, ys = np.empty_like(x), np.empty_like(x)
    for part in (x[:1], x[1:2]):  # the same buffers, twice
        o, y = out[:1], ys[:1]
        fast.velocity_into(np.ascontiguousarray(part), o, y)
        np.testing.assert_array_equal(o, fast.velocity(part))


@pytest.mark.parametrize("name", ["rsds-S2-w32", "rsds-R3xS3-w16", "rk4-S2",
                                  "projected_euclidean_flow-R3xS3"])
def test_groups_of_states_change_no_bit(name):
    """A batch runs through psi in groups of states that share each MLP pass: every group size,
    with a last group shorter than the others, gives the one-state-at-a-time result exactly,
    also with a non-finite state among them (the same error, or the same NaN row: states from
    outside are checked before, by ``normalise_into``)."""
    builds = dict(CASES)
    builds["rk4-S2"] = lambda: RSDS(S2, ATTRACTORS["S2"], {"width": 16, "solver": "rk4",
                                                           "n_charts": 2}, seed=8)
    model = trained_looking(builds[name](), seed=31)
    x = states(model.manifold, model.attractor, seed=32, n_uniform=96)  # 137 states
    alone = FastField(model, group=1)
    want = alone.velocity(x)
    default = FastField(model)
    assert default.group > 1
    for group in (2, 3, default.group, 200):
        np.testing.assert_array_equal(FastField(model, group=group).velocity(x), want)
    np.testing.assert_array_equal(default.velocity(x), want)
    bad = x.copy()
    bad[9, 0] = np.nan
    alone_bad, default_bad = _outcome(alone, bad), _outcome(default, bad)
    assert alone_bad[0] == default_bad[0]
    if alone_bad[0] == "error":
        assert alone_bad[1] == default_bad[1] and alone_bad[1].startswith("state 9:")
    else:
        np.testing.assert_array_equal(default_bad[1], alone_bad[1])
        assert np.isnan(alone_bad[1][9]).all() and np.isfinite(np.delete(alone_bad[1], 9, 0)).all()
    with pytest.raises(ValueError, match="group must be a positive int"):
        FastField(model, group=0)


def _outcome(field, x):
    try:
        return "velocity", field.velocity(x)
    except np.linalg.LinAlgError as err:
        return "error", str(err)
