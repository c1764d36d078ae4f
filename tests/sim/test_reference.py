"""Ruckig twist reference: limits, integration, result codes as status values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import Limits, ReferenceStatus
from sim import quaternion as quat
from sim.reference import TwistReference

DT = 1e-3  # s
REL = 1e-9  # relative slack on limits (float rounding)
POSITION_ATOL = 1e-9  # m
ANGLE_ATOL = 1e-9  # rad


def run(ref, target, ticks):
    rows = []
    for _ in range(ticks):
        assert ref.update(target).ok
        rows.append(np.concatenate((ref.twist, ref.acceleration, ref.jerk)))
    return np.array(rows)


def norms(a):
    return np.linalg.norm(a[:, :3], axis=1), np.linalg.norm(a[:, 3:], axis=1)


def test_limits_hold_and_target_is_reached():
    lim = Limits()
    ref = TwistReference(lim, DT)
    ref.reset(np.zeros(3), quat.IDENTITY)
    target = np.array([3.0, -2.0, 1.0, 0.0, 4.0, -4.0])  # beyond the velocity limits
    rows = np.concatenate((run(ref, target, 800), run(ref, -target, 800),
                           run(ref, np.zeros(6), 800)))
    v, a, j = rows[:, :6], rows[:, 6:12], rows[:, 12:]
    for x, (lin, ang) in ((v, (lim.linear_velocity, lim.angular_velocity)),
                          (a, (lim.linear_acceleration, lim.angular_acceleration)),
                          (j, (lim.linear_jerk, lim.angular_jerk))):
        nl, na = norms(x)
        assert nl.max() <= lin * (1 + REL) and na.max() <= ang * (1 + REL)
    # The clipped target keeps its direction and is reached, then zero is reached.
    clipped = ref.clip_twist(target)
    np.testing.assert_allclose(v[799], clipped, atol=1e-9)
    np.testing.assert_allclose(clipped[:3] / np.linalg.norm(clipped[:3]),
                               target[:3] / np.linalg.norm(target[:3]))
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-12)
    # Commanded jerk agrees with the second difference of the commanded twist.
    fd = np.diff(v, 2, axis=0) / DT**2
    assert np.linalg.norm(fd[:, :3], axis=1).max() <= lim.linear_jerk * 1.01


def test_pose_integrates_the_twist():
    ref = TwistReference(Limits(), DT)
    ref.reset(np.array([0.3, 0.0, 0.5]), quat.IDENTITY)
    twist = np.array([0.1, 0.0, -0.2, 0.0, 0.0, 0.5])
    run(ref, twist, 200)  # reaches the twist
    p0, q0 = ref.position.copy(), ref.orientation.copy()
    run(ref, twist, 1000)  # 1 s at constant twist
    np.testing.assert_allclose(ref.position - p0, twist[:3] * 1.0, atol=POSITION_ATOL)
    expected = quat.integrate(q0, twist[3:], 1.0)
    assert quat.angle_between(ref.orientation, expected) < 1e-6
    assert abs(np.linalg.norm(ref.orientation) - 1.0) < 1e-12


def test_invalid_input_is_a_status_not_an_exception():
    ref = TwistReference(Limits(), DT)
    ref.reset(np.zeros(3), quat.IDENTITY)
    status = ref.update(np.array([np.nan, 0, 0, 0, 0, 0]))
    assert status is ReferenceStatus.ERROR_INVALID_INPUT and not status.ok
    assert "nan" in ref.message.lower()
    np.testing.assert_array_equal(ref.position, np.zeros(3))  # unchanged
    assert ref.update(np.zeros(6)).ok  # recovers with a valid target


def test_follow_window_drags_the_reference():
    ref = TwistReference(Limits(), DT)
    ref.reset(np.zeros(3), quat.IDENTITY)
    measured_q = quat.from_rotation_vector(np.array([0.0, 0.3, 0.0]))
    assert ref.follow(np.array([0.05, 0.0, 0.0]), measured_q, 0.01, 0.05)
    assert np.linalg.norm(ref.position - [0.05, 0.0, 0.0]) == pytest.approx(0.01)
    assert quat.angle_between(ref.orientation, measured_q) == pytest.approx(0.05)
    assert not ref.follow(ref.position, ref.orientation, 0.01, 0.05)


@pytest.mark.parametrize("name", ["linear_velocity", "linear_jerk", "angular_acceleration"])
def test_limits_above_the_panda_or_not_positive_are_refused(name):
    with pytest.raises(ValueError, match=name):
        Limits(**{name: 1e6})
    with pytest.raises(ValueError, match=name):
        Limits(**{name: 0.0})
    with pytest.raises(ValueError, match=name):
        Limits(**{name: math.nan})
