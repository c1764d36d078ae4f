"""The far-field prior (models/far_field.py) and its training settings."""

import math

import pytest
import torch

from models import RSDS, TrainSettings, train
from models.far_field import far_field_loss, far_field_points
from models.manifolds import Euclidean, Sphere

R2 = Euclidean(2)
GOAL = torch.zeros(2, dtype=torch.float64)


def _spiral_demos(n=3, samples=40):
    """Half-turn spirals into the origin of R^2: far from geodesic (straight) paths."""
    t = torch.linspace(0, 1, samples, dtype=torch.float64)[:, None]
    demos = []
    for k in range(n):
        a, r = math.pi * t + 0.4 * k, (1 - t) * (1.0 + 0.1 * k)
        x = torch.cat([r * torch.cos(a), r * torch.sin(a)], dim=1)
        v = torch.zeros_like(x)
        v[:-1] = (x[1:] - x[:-1]) * (samples - 1)
        demos.append((x, v))
    return demos


def _points(xs, radius=0.1, seed=0):
    return far_field_points(R2, xs, GOAL, n=256, radius=radius, goal_radius=0.05,
                            generator=torch.Generator().manual_seed(seed))


def test_points_weigh_by_their_distance_from_the_data_and_not_near_the_goal():
    xs = torch.cat([x for x, _ in _spiral_demos()])
    far = _points(xs)
    d_data = torch.cdist(far.points, xs).min(dim=1).values
    assert far.points.shape == (256, 2) and torch.all(d_data <= 0.4 + 1e-12)
    inside, between, beyond = d_data <= 0.1, (d_data > 0.11) & (d_data < 0.19), d_data >= 0.2
    assert inside.any() and between.any() and beyond.any()
    assert torch.all(far.weights[inside] == 0)  # in the data's tube the velocity MSE decides
    assert torch.all((far.weights[between] > 0) & (far.weights[between] < 1))
    goal_far = far.points.norm(dim=1) > 0.1
    assert torch.all(far.weights[beyond & goal_far] == 1)
    at_goal = far.points.norm(dim=1) <= 0.1
    assert at_goal.any() and torch.all(far.weights[at_goal] == 0)
    assert torch.allclose(far.target.norm(dim=1), torch.ones(256, dtype=torch.float64))


def test_the_demos_target_asks_for_the_nearest_samples_direction():
    demos = _spiral_demos()
    xs = torch.cat([x for x, _ in demos])
    vs = torch.cat([v for _, v in demos])
    far = far_field_points(R2, xs, GOAL, n=256, radius=0.05, goal_radius=0.05,
                           generator=torch.Generator().manual_seed(3), vs=vs, target="demos")
    d_data, nearest = torch.cdist(far.points, xs).min(dim=1)
    along = vs[nearest] / vs[nearest].norm(dim=1, keepdim=True).clamp_min(1e-300)
    counted = (vs[nearest].norm(dim=1) > 0) & (far.points.norm(dim=1) > 0.1)
    assert (counted & (d_data <= 0.05)).sum() > 10 and (counted & (d_data >= 0.1)).sum() > 10
    assert torch.allclose(far.target[counted], along[counted], atol=1e-12)  # inside the tube too
    assert torch.all(far.weights[counted] == 1)
    at_rest = vs[nearest].norm(dim=1) == 0  # each spiral's last sample
    assert at_rest.any() and torch.all(far.weights[at_rest] == 0)
    at_goal = far.points.norm(dim=1) <= 0.1
    assert torch.all(far.weights[at_goal] == 0)
    with pytest.raises(ValueError, match="far-field target"):
        far_field_points(R2, xs, GOAL, n=8, radius=0.05, goal_radius=0.05,
                         generator=torch.Generator(), vs=vs, target="nearest")
    with pytest.raises(ValueError, match="velocities"):
        far_field_points(R2, xs, GOAL, n=8, radius=0.05, goal_radius=0.05,
                         generator=torch.Generator(), target="demos")


def test_the_demos_target_is_tangent_at_its_points_on_the_sphere():
    s2 = Sphere(2)
    goal = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    g = torch.Generator().manual_seed(2)
    xs = s2.random_uniform(40, generator=g, dtype=torch.float64, center=goal, radius=1.0)
    vs = s2.proju(xs, torch.randn(xs.shape, generator=g, dtype=torch.float64))
    far = far_field_points(s2, xs, goal, n=64, radius=0.1, goal_radius=0.05, generator=g, vs=vs,
                           target="demos")
    assert torch.allclose(far.points.norm(dim=1), torch.ones(64, dtype=torch.float64))
    assert (far.target * far.points).sum(-1).abs().max() < 1e-12
    assert torch.allclose(far.target.norm(dim=1), torch.ones(64, dtype=torch.float64))
    _, nearest = s2.dist(far.points.unsqueeze(1), xs.unsqueeze(0)).min(dim=1)
    back = s2.transp(far.points, xs[nearest], far.target)  # transported back: the sample's own
    cos = (back * vs[nearest]).sum(-1) / vs[nearest].norm(dim=1)
    assert torch.allclose(cos, torch.ones(64, dtype=torch.float64), atol=1e-10)


@pytest.mark.parametrize("manifold, goal", [
    (R2, GOAL), (Sphere(2), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))])
def test_the_geodesic_field_has_no_far_field_loss(manifold, goal):
    g = torch.Generator().manual_seed(1)
    xs = manifold.random_uniform(50, generator=g, dtype=torch.float64, center=goal, radius=1.0)
    far = far_field_points(manifold, xs, goal, n=64, radius=0.05, goal_radius=0.05, generator=g)
    model = RSDS.geodesic(manifold, goal, speed=0.5, goal_radius=0.05)
    assert far.weights.sum() > 1.0
    assert far_field_loss(model, far, 0.5).item() < 1e-20


def test_training_with_the_prior_heads_for_the_goal_away_from_the_demonstrations():
    demos = _spiral_demos()
    xs = torch.cat([x for x, _ in demos])
    far = _points(xs, radius=0.1, seed=7)
    losses = {}
    for weight in (0.0, 10.0):
        model = train(demos, R2, epochs=40, lr=1e-2, lr_decay_epoch=0, far_weight=weight,
                      far_radius=0.1, progress=False)
        losses[weight] = far_field_loss(model, far, 1.0).item()
        assert model.metadata["far_weight"] == weight
        assert ("far_loss_final" in model.metadata) == (weight > 0)
    assert losses[10.0] < 0.5 * losses[0.0]


def test_training_with_the_demos_target_fits_it():
    demos = _spiral_demos(n=1)  # one spiral: no two demonstrations disagree near each other
    xs = torch.cat([x for x, _ in demos])
    vs = torch.cat([v for _, v in demos])
    far = far_field_points(R2, xs, GOAL, n=256, radius=0.1, goal_radius=0.05,
                           generator=torch.Generator().manual_seed(7), vs=vs, target="demos")
    losses = {}
    for weight in (0.0, 10.0):
        model = train(demos, R2, epochs=40, lr=1e-2, lr_decay_epoch=0, far_weight=weight,
                      far_radius=0.1, far_target="demos", progress=False)
        losses[weight] = far_field_loss(model, far, 1.0).item()
        assert model.metadata["far_target"] == "demos"
    # the nearest sample's direction still jumps from sample to sample, which no smooth field
    # matches exactly: about half of the loss goes in 40 epochs (0.0045 against 0.0088)
    assert losses[10.0] < 0.7 * losses[0.0]


@pytest.mark.parametrize("field, value", [("far_weight", -1.0), ("far_radius", 0.0),
                                          ("far_target", "nearest")])
def test_bad_far_field_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        TrainSettings(**{field: value})
