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
