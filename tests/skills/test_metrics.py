"""Metrics on hand-made trajectories with known answers."""

import math

import numpy as np
import pytest
import torch

from models.manifolds import Euclidean, Sphere
from skills.metrics import dtw, dtwd, max_off_manifold, resample, velocity_mse

S2 = Sphere(2)
DTWD_ATOL = 1e-9  # rad


def small_circle_pair(d: float, n: int, lon_span: float = 1.0):
    """The equator arc over longitudes [0, lon_span] and the small circle at latitude d (at
    geodesic distance d from the arc) over the same longitudes, n points each."""
    lon = torch.linspace(0.0, lon_span, n, dtype=torch.float64)
    arc = torch.stack([torch.cos(lon), torch.sin(lon), torch.zeros_like(lon)], dim=-1)
    small = torch.stack([math.cos(d) * torch.cos(lon), math.cos(d) * torch.sin(lon),
                         torch.full_like(lon, math.sin(d))], dim=-1)
    return arc, small


def random_path(seed, n=40):
    g = torch.Generator().manual_seed(seed)
    steps = 0.05 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    x = [S2.projx(torch.randn(3, generator=g, dtype=torch.float64))]
    for s in steps[1:]:
        x.append(S2.expmap(x[-1], S2.proju(x[-1], s)))
    return torch.stack(x)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dtwd_of_a_path_with_itself_is_zero(seed):
    path = random_path(seed)
    assert dtwd(S2, path, path) == pytest.approx(0.0, abs=DTWD_ATOL)


@pytest.mark.parametrize("d", [0.01, 0.1, 0.5])
@pytest.mark.parametrize("n_demo, n_repro", [(100, 100), (100, 199), (397, 199)])
def test_dtwd_of_great_circle_arc_against_small_circle_is_d(d, n_demo, n_repro):
    # Resampling to 100 points lands on samples here (99 divides T - 1), so the answer is exact.
    arc, _ = small_circle_pair(d, n_demo)
    _, small = small_circle_pair(d, n_repro)
    assert dtwd(S2, arc, small, length=100) == pytest.approx(d, abs=DTWD_ATOL)
    assert dtwd(S2, small, arc, length=100) == pytest.approx(d, abs=DTWD_ATOL)


def test_dtwd_small_circle_between_samples_is_d_to_interpolation_error():
    # Between samples the resampled small circle follows the chord geodesic, a little off it.
    d = 0.1
    arc, _ = small_circle_pair(d, 30)
    _, small = small_circle_pair(d, 80)
    assert dtwd(S2, arc, small, length=100) == pytest.approx(d, rel=1e-3)


def test_dtwd_tolerates_a_time_shift_that_plain_distance_does_not():
    # Same curve, the reproduction lingers at the start: DTW aligns it (cost 0 per pair).
    arc, _ = small_circle_pair(0.1, 60)
    lagging = torch.cat([arc[:1].expand(20, -1), arc])
    assert dtwd(S2, arc, lagging, length=160) < 0.02 * dtwd(S2, arc, arc.flip(0), length=160)


def test_dtw_known_matrix():
    cost = np.array([[0.0, 1.0, 5.0],
                     [2.0, 0.0, 1.0]])
    total, steps = dtw(cost)
    # path (0,0) (1,1) (1,2): 0 + 0 + 1 over 3 pairs
    assert (total, steps) == (1.0, 3)


def test_resample_keeps_ends_and_geodesic_spacing():
    arc, _ = small_circle_pair(0.0, 11)  # lon 0, 0.1, ..., 1.0
    out = resample(S2, arc, 21)
    torch.testing.assert_close(out[0], arc[0])
    torch.testing.assert_close(out[-1], arc[-1])
    gaps = S2.dist(out[:-1], out[1:])
    torch.testing.assert_close(gaps, torch.full_like(gaps, 0.05))


def test_velocity_mse_and_off_manifold():
    class Constant:
        def velocity(self, x):
            return torch.ones_like(x)

    x = torch.zeros(5, 3, dtype=torch.float64)
    v = torch.zeros(5, 3, dtype=torch.float64)
    v[:, 0] = 3.0  # errors (-2, 1, 1): mean of squares (4 + 1 + 1) / 3
    assert velocity_mse(Constant(), x, v) == pytest.approx(2.0)
    p = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]], dtype=torch.float64)
    assert max_off_manifold(S2, p) == pytest.approx(0.5)
    assert max_off_manifold(Euclidean(3), p) == 0.0


# --- the study's rollouts on the compiled path ------------------------------------------------
def _models():
    from models import RSDS, EuclideanFlow
    from models.manifolds import SPD

    s3 = Sphere(3)
    goal = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    return {"rsds-S3": RSDS(s3, goal, {"width": 16, "speed": 0.7}, seed=1),
            "euclidean_flow-S3": EuclideanFlow(s3, goal, {"width": 16}, seed=2),
            "projected-S3": EuclideanFlow(s3, goal, {"width": 16}, projected=True, seed=3),
            "rsds-SPD2": RSDS(SPD(2), torch.eye(2, dtype=torch.float64).reshape(4),
                              {"width": 8, "speed": 0.7}, seed=4)}


@pytest.mark.parametrize("name", ["rsds-S3", "euclidean_flow-S3", "projected-S3", "rsds-SPD2"])
def test_study_rollouts_match_the_torch_rollouts_and_success_rate(name):
    """The study's rollouts (compiled velocities, SPD(2) included) are models.rollout's to
    rounding, and the success rate is models.success_rate's."""
    from models.evaluate import rollout as torch_rollout
    from models.evaluate import success_rate
    from models.fast import compile_field
    from skills import metrics

    model = _models()[name]
    compile_field(model)  # raises if the compiled path does not take it
    assert metrics.velocity_function(model) != model.velocity
    g = torch.Generator().manual_seed(0)
    # the reference rollout is the torch path, slow on SPD on a loaded CPU
    n, steps = (3, 2) if name.endswith("SPD2") else (12, 20)
    x0 = model.manifold.random_uniform(n, generator=g, dtype=torch.float64,
                                       center=model.attractor, radius=0.5)
    ours = metrics.rollout(model, x0, 0.05, steps)
    ref = torch_rollout(model, x0, 0.05, steps)
    assert ours.shape == ref.shape == (steps + 1, n, model.manifold.ambient_dim)
    assert torch.allclose(ours, ref, atol=1e-8, rtol=0)
    assert torch.equal(metrics.rollout(model, x0, 0.05, steps, keep_path=False), ours[-1])
    if name == "rsds-S3":  # the default schedule (400 steps), on the cheap geodesic field
        from models import RSDS

        geo = RSDS.geodesic(model.manifold, model.attractor, speed=0.7, goal_radius=0.05)
        rate = metrics.stability(geo, n_starts=50, seed=0)
        assert rate["success_rate"] == success_rate(geo, n_starts=50, seed=0) == 1.0
        assert metrics.stability(geo, n_starts=50, seed=0, keep_paths=True)["success"].all()


def test_compiled_velocities_of_non_finite_states_are_nan():
    from skills import metrics

    model = _models()["rsds-S3"]
    x = model.manifold.random_uniform(4, generator=torch.Generator().manual_seed(1))
    x[2] = float("nan")
    v = metrics.velocity_function(model)(x)
    assert torch.isnan(v[2]).all() and torch.isfinite(v[[0, 1, 3]]).all()
    assert torch.allclose(v[[0, 1, 3]], model.velocity(x[[0, 1, 3]]), atol=1e-9, rtol=0)


def test_a_compiled_field_that_disagrees_with_the_model_is_not_used(monkeypatch):
    """The study checks the compiled path against the model before using it: a compiled
    field of another model (as kernels that compute another field would be) is refused."""
    from models import reproduction
    from models.fast import compile_field
    from skills import metrics

    models_ = _models()
    model, other = models_["rsds-S3"], models_["projected-S3"]
    monkeypatch.setattr(reproduction, "compile_field", lambda m: compile_field(other))
    with pytest.warns(RuntimeWarning, match="differs from the model"):
        assert metrics.velocity_function(model) == model.velocity
