"""The PyBullet world: construct/step/close, compensation, reset, wrench, camera, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from sim import HOME_JOINTS, Robot, Simulation
from sim import quaternion as quat

HOLD_ATOL = 1e-4  # m, drift of the held robot in 1 s
HOME_TOOL_POSITION = np.array([0.307, 0.0, 0.485])  # m, tool at HOME_JOINTS
HOME_ATOL = 2e-3  # m


def test_construct_step_close():
    sim = Simulation()
    state = sim.measure()
    assert state.joint_positions.shape == (7,) and state.jacobian.shape == (6, 7)
    assert state.mass_matrix.shape == (7, 7)
    np.testing.assert_allclose(state.joint_positions, HOME_JOINTS, atol=1e-9)
    np.testing.assert_allclose(state.tool_position, HOME_TOOL_POSITION, atol=HOME_ATOL)
    # Tool z axis points down at home.
    np.testing.assert_allclose(quat.rotate(state.tool_orientation, [0, 0, 1.0]), [0, 0, -1.0],
                               atol=1e-3)
    for _ in range(10):
        sim.step(state.bias_torques)
    assert sim.steps == 10 and sim.time == pytest.approx(0.01)
    sim.close()
    sim.close()  # idempotent


def test_gravity_compensated_robot_holds(robot):
    robot.reset()
    p0 = robot.state.tool_position.copy()
    for _ in range(1000):
        robot.tick()
    assert np.linalg.norm(robot.state.tool_position - p0) < HOLD_ATOL


def test_uncompensated_robot_falls():
    """The velocity motors are really off: zero torque lets the arm fall."""
    with Simulation() as sim:
        p0 = sim.measure().tool_position
        for _ in range(200):
            sim.step(np.zeros(7))
        assert np.linalg.norm(sim.measure().tool_position - p0) > 0.01


def test_reset_to_given_joints(robot):
    joints = HOME_JOINTS + np.array([0.3, 0.1, -0.2, 0.2, 0.1, -0.1, 0.5])
    state = robot.reset(joints)
    np.testing.assert_allclose(state.joint_positions, joints, atol=1e-9)
    np.testing.assert_allclose(state.joint_velocities, 0.0, atol=1e-12)
    np.testing.assert_allclose(robot.reference.position, state.tool_position)
    with pytest.raises(ValueError, match="7 finite"):
        robot.reset(np.full(7, np.nan))
    robot.reset()
    np.testing.assert_allclose(robot.state.joint_positions, HOME_JOINTS, atol=1e-9)


def test_jacobian_matches_tool_motion(robot):
    robot.reset()
    robot.sim.apply_wrench([10.0, -5.0, 8.0], [0.5, 0.0, -0.3], 0.05)
    for _ in range(50):
        robot.tick()
    s0 = robot.state
    robot.tick()
    s1 = robot.state
    dt = robot.time_step
    v_fd = (s1.tool_position - s0.tool_position) / dt
    w_fd = quat.to_rotation_vector(quat.multiply(s1.tool_orientation,
                                                 quat.conjugate(s0.tool_orientation))) / dt
    twist = 0.5 * (s0.tool_twist + s1.tool_twist)
    assert np.linalg.norm(twist[:3]) > 0.01  # it moves
    np.testing.assert_allclose(v_fd, twist[:3], atol=2e-3)  # m/s
    np.testing.assert_allclose(w_fd, twist[3:], atol=2e-2)  # rad/s


def test_wrench_pushes_the_hand_in_its_direction(robot):
    robot.reset()
    p0 = robot.state.tool_position.copy()
    robot.sim.apply_wrench([0.0, 30.0, 0.0], [0.0, 0.0, 0.0], 0.2)
    assert robot.sim.wrench_active
    for _ in range(200):
        robot.tick()
    d = robot.state.tool_position - p0
    assert d[1] > 0.005 and abs(d[1]) > 3 * abs(d[0])  # m, pushed along +y
    assert not robot.sim.wrench_active
    with pytest.raises(ValueError):
        robot.sim.apply_wrench([np.nan, 0, 0], [0, 0, 0], 0.1)


def test_camera_image_headless(robot):
    img = robot.sim.camera_image(64, 48)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    assert img.std() > 1.0  # not a blank frame


def test_same_inputs_same_result():
    def run():
        with Simulation() as sim:
            robot = Robot(sim)
            sim.apply_wrench([5.0, 20.0, -10.0], [0.0, 1.0, 0.0], 0.1)
            for _ in range(300):
                robot.tick(np.array([0.1, 0.0, -0.05, 0.0, 0.2, 0.0]))
            return robot.state.joint_positions

    np.testing.assert_array_equal(run(), run())
