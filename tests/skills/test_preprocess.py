"""Each preprocessing step on synthetic data with a known answer, and the whole pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from skills import preprocess as pp

POSE = "R3xS3"
SPEC = {"type": "product", "factors": [{"type": "euclidean", "dim": 3},
                                       {"type": "sphere", "dim": 3}]}


def about_z(angle):
    angle = np.asarray(angle, dtype=float)
    return np.stack([0 * angle, 0 * angle, np.sin(angle / 2), np.cos(angle / 2)], axis=-1)


def line(t, speed=0.1):
    """A pose moving along x at `speed` m/s while turning at 0.5 rad/s about z."""
    return np.hstack([np.stack([speed * t, 0 * t, 0.3 + 0 * t], axis=1), about_z(0.5 * t)])


def test_sign_continuity_undoes_flips():
    x = line(np.linspace(0, 2, 21))
    flipped = x.copy()
    flipped[5:9, 3:] *= -1
    np.testing.assert_allclose(pp.sign_continuity(flipped), x)


def test_trim_rest_drops_both_resting_ends():
    t = np.arange(0, 5, 0.1)
    moving = (t >= 1.0) & (t <= 3.0)
    x = line(np.clip(t, 1.0, 3.0) - 1.0)
    tt, xx = pp.trim_rest(t, x, 0.005)
    assert len(xx) == moving.sum()
    assert tt[0] == 0.0
    np.testing.assert_allclose(xx[0], x[10]), np.testing.assert_allclose(xx[-1], x[30])


def test_lowpass_removes_tremor_without_lag():
    t = np.arange(0, 4, 0.01)
    smooth = np.stack([np.sin(0.5 * np.pi * t)] * 3, axis=1) * 0.1
    tremor = 0.002 * np.sin(2 * np.pi * 12 * t)[:, None]  # 12 Hz
    y = pp.lowpass(t, smooth + tremor, 2.0, pose=False)
    inner = slice(20, -20)
    assert np.abs(y - smooth)[inner].max() < 3e-4  # the tremor gone, and no lag
    lag = np.argmax(np.correlate(y[:, 0], smooth[:, 0], "full")) - (len(t) - 1)
    assert lag == 0


def test_resample_onto_one_rate_is_exact_on_a_line():
    t = np.sort(np.r_[0.0, np.random.default_rng(0).uniform(0, 2, 50), 2.0])
    tt, xx = pp.resample(t, line(t), 10.0)
    np.testing.assert_allclose(tt, np.arange(0, 2.0001, 0.1), atol=1e-12)
    np.testing.assert_allclose(xx, line(tt), atol=1e-9)


def test_goal_hemisphere_flips_a_whole_demonstration():
    x = line(np.linspace(0, 1, 11))
    y = x.copy()
    y[:, 3:] *= -1
    np.testing.assert_allclose(pp.goal_hemisphere(y, x[-1, 3:]), x)


def test_shift_is_a_translation_and_a_left_multiplication():
    x = line(np.linspace(0, 2, 21))
    target = np.r_[0.5, 0.1, 0.2, about_z(2.0)]
    y = pp.shift_to_target(x, target)
    np.testing.assert_allclose(y[-1], target, atol=1e-12)
    np.testing.assert_allclose(y[:, :3] - x[:, :3], (target[:3] - x[-1, :3])[None].repeat(21, 0))
    # an isometry: the angle between any two samples is kept
    ang = lambda q: 2 * np.arccos(np.clip(np.abs(q @ q.T), 0, 1))  # noqa: E731 (a local)
    np.testing.assert_allclose(ang(y[:, 3:]), ang(x[:, 3:]), atol=1e-6)
    np.testing.assert_allclose(y[:, 3:], about_z(0.5 * np.linspace(0, 2, 21) + 1.0), atol=1e-9)


def test_velocities_from_log_maps():
    from models.manifolds import manifold_from_spec

    t = np.linspace(0, 2, 21)
    v = pp.velocities(line(t), 10.0, manifold_from_spec(SPEC))
    np.testing.assert_allclose(v[:-1, :3], [[0.1, 0, 0]] * 20, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(v[:-1, 3:], axis=1), 0.25, atol=1e-9)  # ω/2
    np.testing.assert_allclose(v[-1], 0)


def test_pipeline_gives_demos_ending_at_one_target():
    rng = np.random.default_rng(1)
    recordings = []
    for k in range(3):
        t = np.arange(0, 4, 0.02)
        x = line(np.clip(t - 0.5, 0, 2.5))
        x[:, :3] += rng.normal(0, 0.01, 3)
        x[:, :3] += rng.normal(0, 1e-4, (len(t), 3))  # tremor
        x[k::7, 3:] *= -1  # sign flips of the sensor
        recordings.append((t, x))
    demos = pp.preprocess(recordings, SPEC, rate_hz=10.0)
    ends = np.array([x[-1] for x, _ in demos])
    np.testing.assert_allclose(ends, ends[:1].repeat(3, 0), atol=1e-12)
    for x, v in demos:
        assert np.all(np.sum(x[1:, 3:] * x[:-1, 3:], axis=1) > 0)
        assert 26 <= len(x) <= 42 and np.allclose(v[-1], 0)  # 2.5 s moving, ±0.4 s of filter


@pytest.mark.parametrize("bad, match", [
    (lambda t, x: (t[:1], x[:1]), "1 sample"),
    (lambda t, x: (t, np.where(np.arange(len(t))[:, None] == 3, np.nan, x)), "NaN"),
    (lambda t, x: (t[::-1], x), "increase"),
    (lambda t, x: (t, x * np.r_[1, 1, 1, 2, 2, 2, 2]), "non-unit"),
    (lambda t, x: (t, x - np.r_[0.2, 0, 0, 0, 0, 0, 0] * (t > -1)[:, None]), "inconsistent end"),
])
def test_bad_demonstrations_name_the_problem(bad, match):
    t = np.linspace(0, 2, 21)
    good = (t, line(t))
    with pytest.raises(ValueError, match=f"demonstration 1: .*{match}"):
        pp.preprocess([good, bad(*good), good], SPEC)
