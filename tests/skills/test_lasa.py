"""LASA on S^2: the projection keeps geodesic distances to the goal as scaled planar distances."""

import math

import numpy as np
import pytest
import torch

from models.manifolds import Sphere
from skills.lasa import PAPER_SHAPES, load_shape, planar_demos, to_sphere

DIST_ATOL = 1e-12  # rad
TANGENT_ATOL = 1e-12  # rad/s, normal component of a velocity
S2 = Sphere(2)


@pytest.mark.parametrize("name", PAPER_SHAPES)
def test_geodesic_distance_to_goal_is_scaled_planar_distance(name):
    skill = load_shape(name, subsample=1)
    raw = planar_demos(name)
    order = [i for i in range(7) if i != skill.held_out] + [skill.held_out]
    for (x, _), i in zip(skill.demos, order, strict=True):
        planar = torch.as_tensor(raw[i][0])
        d = S2.dist(x, skill.goal.expand_as(x))
        torch.testing.assert_close(d, skill.scale * planar.norm(dim=-1), rtol=0, atol=DIST_ATOL)
    far = max(S2.dist(x, skill.goal.expand_as(x)).max() for x, _ in skill.demos)
    assert abs(far - skill.radius) < DIST_ATOL, "the farthest sample lies at the radius"


def test_radius_parameter_scales_the_shape():
    for radius in (0.3, 1.0, 2.0):
        skill = load_shape("WShape", radius=radius, subsample=1)
        far = max(S2.dist(x, skill.goal.expand_as(x)).max().item() for x, _ in skill.demos)
        assert far == pytest.approx(radius, abs=DIST_ATOL)


def test_planar_directions_are_kept_on_the_fixed_basis():
    p = torch.tensor([[3.0, 0.0], [0.0, -2.0], [0.0, 0.0]], dtype=torch.float64)
    x = to_sphere(p, scale=0.25)
    torch.testing.assert_close(x[0], torch.tensor([math.sin(0.75), 0, math.cos(0.75)],
                                                  dtype=torch.float64))
    torch.testing.assert_close(x[1], torch.tensor([0, -math.sin(0.5), math.cos(0.5)],
                                                  dtype=torch.float64))
    torch.testing.assert_close(x[2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))


def test_skill_layout_and_velocities():
    skill = load_shape("GShape", subsample=10)
    assert len(skill.train_demos) == 6 and skill.held_out == 6
    assert skill.manifold == S2
    torch.testing.assert_close(skill.goal, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    raw_test = planar_demos("GShape")[6][0]
    x_test = skill.test_demo[0]
    assert x_test.shape == (101, 3)  # 0, 10, ..., 990 and the last sample 999
    torch.testing.assert_close(x_test[0], to_sphere(torch.as_tensor(raw_test[0]), skill.scale))
    for (x, v), t in zip(skill.demos, skill.times, strict=True):
        S2.assert_point(x, atol=1e-12)
        assert S2.check_tangent(x, v, atol=TANGENT_ATOL) is None
        torch.testing.assert_close(x[-1], skill.goal)
        assert torch.all(v[-1] == 0)
        # Exp_{x_t}(v_t dt) lands on the next sample: the velocities are the Log maps.
        nxt = S2.expmap(x[:-1], v[:-1] * (t[1:] - t[:-1]).unsqueeze(-1))
        torch.testing.assert_close(nxt, x[1:], rtol=0, atol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    ({"radius": 0.0}, "radius"), ({"radius": 4.0}, "radius"), ({"subsample": 0}, "subsample"),
    ({"held_out": 7}, "held_out")])
def test_bad_arguments_say_why(kwargs, match):
    with pytest.raises(ValueError, match=match):
        load_shape("GShape", **kwargs)


def test_unknown_shape_lists_the_valid_ones():
    with pytest.raises(ValueError, match="valid shapes: .*GShape"):
        load_shape("GSHape")


def test_planar_demos_end_at_the_origin():
    for p, t in planar_demos("Sshape"):
        assert p.shape == (1000, 2) and t.shape == (1000,)
        np.testing.assert_allclose(p[-1], 0.0, atol=1e-12)
