"""Cartesian impedance: the tracking-error test that justifies the default gains, torque limits."""

from __future__ import annotations

import numpy as np
import pytest

from sim import Gains, Robot
from sim import quaternion as quat
from sim.world import JOINT_TORQUE_LIMITS

# Tracking a reference that Ruckig drives through full-speed reversals at the default limits
# (0.5 m/s and 1 rad/s at once, 2 m/s^2, 5 rad/s^2). Measured: 1.5 mm, 0.34 deg (10 mm and
# 3.5 deg without the acceleration feed-forward).
TRACKING_POSITION_ATOL = 0.0025  # m
TRACKING_ORIENTATION_ATOL = np.radians(0.75)  # rad
TORQUE_STEP_ATOL = 1.0 + 1e-9  # Nm per 1 ms tick = the Panda's 1000 Nm/s
SETTLE_ATOL = 5e-4  # m, after 0.5 s
OVERSHOOT_ATOL = 1e-3  # m

DIRECTIONS = [  # (linear direction, rotation axis), each run forward then backward for 0.3 s
    ([1, 0, 0], [0, 0, 1]),
    ([0, 1, 0], [1, 0, 0]),
    ([0, 0, 1], [0, 1, 0]),
    ([1, 1, 1], [1, -1, 0]),
]


@pytest.fixture
def tracking_robot(robot):
    """The module's robot with the follow window off: pure tracking of the Ruckig reference."""
    saved = robot.follow_window_m, robot.follow_window_rad
    robot.follow_window_m = robot.follow_window_rad = np.inf
    robot.reset()
    yield robot
    robot.follow_window_m, robot.follow_window_rad = saved


@pytest.mark.timeout(60)
def test_tracks_a_moving_reference_at_the_default_limits(tracking_robot):
    robot = tracking_robot
    lim = robot.limits
    prev = robot.controller.torques.copy()
    worst = {"position": (0.0, None), "orientation": (0.0, None)}
    for i, (d, a) in enumerate(DIRECTIONS):
        d, a = np.array(d) / np.linalg.norm(d), np.array(a) / np.linalg.norm(a)
        for sign in (1.0, -1.0):
            twist = sign * np.concatenate((lim.linear_velocity * d, lim.angular_velocity * a))
            for k in range(300):
                assert robot.tick(twist).ok
                s, ref = robot.state, robot.reference
                ep = np.linalg.norm(s.tool_position - ref.position)
                eo = quat.angle_between(s.tool_orientation, ref.orientation)
                where = f"segment {i} sign {sign:+.0f} tick {k}"
                worst["position"] = max(worst["position"], (ep, where), key=lambda w: w[0])
                worst["orientation"] = max(worst["orientation"], (eo, where), key=lambda w: w[0])
                tau = robot.controller.torques
                assert np.all(np.abs(tau) <= JOINT_TORQUE_LIMITS), where
                assert np.max(np.abs(tau - prev)) <= TORQUE_STEP_ATOL, where
                prev = tau.copy()
    assert worst["position"][0] < TRACKING_POSITION_ATOL, worst["position"]
    assert worst["orientation"][0] < TRACKING_ORIENTATION_ATOL, worst["orientation"]


@pytest.mark.timeout(30)
def test_step_response_settles_without_overshoot(robot):
    """A reference 2 cm away (a step, the hardest input): reach it, critically damped, in 0.5 s."""
    robot.reset()
    s = robot.state
    target = s.tool_position + np.array([0.0, 0.02, 0.0])
    zero = np.zeros(6)
    ys = []
    for _ in range(500):
        ys.append(robot.track(target, s.tool_orientation, zero, zero).tool_position[1])
    ys = np.array(ys) - s.tool_position[1]
    assert abs(ys[-1] - 0.02) < SETTLE_ATOL
    assert ys.max() - 0.02 < OVERSHOOT_ATOL


def test_torque_saturation_and_rate_limit(robot):
    """An absurd reference asks for huge torques: the command stays within the Panda's limits."""
    robot.reset()
    s = robot.state
    prev = robot.controller.torques.copy()
    far = s.tool_position + np.array([5.0, 5.0, 5.0])
    for _ in range(200):
        robot.track(far, s.tool_orientation, np.zeros(6))
        tau = robot.controller.torques
        assert np.all(np.abs(tau) <= JOINT_TORQUE_LIMITS)
        assert np.max(np.abs(tau - prev)) <= TORQUE_STEP_ATOL
        prev = tau.copy()
    assert np.any(np.isclose(np.abs(tau), JOINT_TORQUE_LIMITS))  # it did saturate
    robot.reset()


def test_gains_are_validated():
    with pytest.raises(ValueError, match="translational_stiffness"):
        Gains(translational_stiffness=-1.0)
    with pytest.raises(ValueError, match="nullspace_damping"):
        Gains(nullspace_damping=float("nan"))


def test_custom_gains_are_used(robot):
    soft = Robot(robot.sim, gains=Gains(translational_stiffness=300.0, damping_ratio=0.7))
    assert soft.controller.gains.translational_stiffness == 300.0
    robot.reset()
