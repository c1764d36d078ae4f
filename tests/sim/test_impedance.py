"""Cartesian impedance: the tracking-error test that justifies the default gains, torque limits."""

from __future__ import annotations

from dataclasses import replace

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


def _law_in_numpy(ctrl, state, ref_position, ref_orientation, ref_twist, ref_acceleration):
    """The law of sim/impedance.py's docstring written out in numpy, as it ran before it was
    compiled: the reference the compiled law must equal."""
    g = ctrl.gains
    k = np.repeat([g.translational_stiffness, g.rotational_stiffness], 3)
    e = np.concatenate((state.tool_position - ref_position, quat.to_rotation_vector(
        quat.multiply(state.tool_orientation, quat.conjugate(ref_orientation)))))
    jac = state.jacobian
    lam_inv = jac @ np.linalg.solve(state.mass_matrix, jac.T) + 1e-6 * np.eye(6)
    w, v = np.linalg.eigh(lam_inv)
    sqrt_lam = (v / np.sqrt(w)) @ v.T
    ks = np.sqrt(k)
    damping = g.damping_ratio * (sqrt_lam * ks + ks[:, None] * sqrt_lam)
    wrench = -k * e - damping @ (state.tool_twist - ref_twist)
    if ref_acceleration is not None:
        wrench += np.linalg.inv(lam_inv) @ ref_acceleration
    null = np.eye(7) - jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), jac)
    posture = g.nullspace_stiffness * (ctrl.home_joints - state.joint_positions) \
        - g.nullspace_damping * state.joint_velocities
    return jac.T @ wrench + null @ posture + state.bias_torques, e


def test_the_compiled_law_is_the_law_in_numpy(robot):
    """Along a real run (measured states, Ruckig references, with and without the acceleration
    feed-forward) and on random states far from any the robot reaches, including a mass matrix
    that is not positive definite (the compiled Cholesky gives way to a general solve)."""
    robot.reset()
    ctrl = robot.controller
    rng = np.random.default_rng(5)
    twist = np.array([0.2, -0.1, 0.1, 0.5, 0.0, -0.3])
    cases = []
    for k in range(400):
        robot.tick(twist if k < 200 else -twist)
        if k % 20 == 0:
            r = robot.reference
            cases.append((robot.state, r.position, r.orientation, r.twist, r.acceleration))
    for _ in range(20):
        a = rng.normal(size=(7, 7))
        state = replace(robot.state, jacobian=rng.normal(size=(6, 7)),
                        mass_matrix=a @ a.T + 0.1 * np.eye(7),
                        tool_twist=rng.normal(size=6), joint_velocities=rng.normal(size=7))
        cases.append((state, rng.normal(size=3), quat.normalize(rng.normal(size=4)),
                      rng.normal(size=6), rng.normal(size=6)))
    # invertible, not SPD; the joint it makes negative moves no part of the tool (its column of
    # J is zero), so that J M^-1 J^T stays positive definite and the law finite
    indefinite = np.diag([1.0, 2.0, -0.5, 1.0, 3.0, 1.0, 2.0])
    jac = rng.normal(size=(6, 7))
    jac[:, 2] = 0.0
    cases.append((replace(robot.state, mass_matrix=indefinite, jacobian=jac), *cases[-1][1:]))
    for state, *ref in cases:
        for acc in (ref[3], None):
            tau = ctrl.law(state, *ref[:3], acc)
            expected, error = _law_in_numpy(ctrl, state, *ref[:3], acc)
            assert np.all(np.isfinite(expected))
            scale = max(1.0, np.max(np.abs(expected)))
            assert np.max(np.abs(tau - expected)) <= 1e-9 * scale
            assert np.allclose(ctrl.last_error, error, rtol=0, atol=1e-12)
    robot.reset()


def test_the_compiled_limit_is_np_clip(robot):
    ctrl = robot.controller
    rng = np.random.default_rng(6)
    step, limits = ctrl.max_torque_step, ctrl.torque_limits
    for _ in range(200):
        last = rng.uniform(-1.2, 1.2, 7) * limits
        tau = last + rng.normal(scale=3.0, size=7)
        tau[rng.integers(7)] = rng.choice([np.nan, 1e9, -1e9, tau[0]])
        expected = np.clip(np.clip(tau, last - step, last + step), -limits, limits)
        ctrl.torques = last
        got = ctrl.limit(tau)
        assert np.array_equal(got, expected, equal_nan=True) and ctrl.torques is got
    robot.reset()  # the limiter starts again from the torque that holds the robot
