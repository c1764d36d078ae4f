"""Holding with no execution: the physics steps until the robot is at rest, then only the
clock does (what an idle simulator spends its core on), and anything that can move it ends
the rest at once."""

from __future__ import annotations

import numpy as np

from sim.robot import REST_TICKS

POSITION_ATOL = 1e-6  # m: what stepping at rest would have moved the tool, and more


def _hold(robot, ticks: int) -> int:
    """Hold `ticks` periods; how many of them stepped the physics."""
    return sum(robot.hold() for _ in range(ticks))


def test_at_rest_only_the_clock_steps_and_the_pose_stays(home_robot):
    robot = home_robot
    assert _hold(robot, REST_TICKS + 50) == REST_TICKS  # steps until at rest, then rests
    pose, steps = robot.state.pose, robot.sim.steps
    t = robot.state.time
    assert _hold(robot, 500) == 0
    assert robot.sim.steps == steps + 500 and robot.state.time == t + 500 * robot.time_step
    np.testing.assert_array_equal(robot.state.pose, pose)
    for _ in range(500):  # the physics, had it stepped, would have found the same pose
        robot.tick()
    np.testing.assert_allclose(robot.state.pose, pose, atol=POSITION_ATOL)


def test_a_push_a_motion_or_a_reset_ends_the_rest(home_robot):
    robot = home_robot
    _hold(robot, REST_TICKS + 10)
    assert not robot.hold()
    robot.sim.apply_wrench(np.array([0.0, 20.0, 0.0]), duration_s=0.05)
    pose = robot.state.pose
    assert _hold(robot, 100) == 100  # the push, then the motion it left
    assert np.linalg.norm(robot.state.pose[:3] - pose[:3]) > 1e-4
    _hold(robot, 3000)
    assert not robot.hold()  # braked, at rest again
    robot.tick(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0]))  # an execution's tick moves it
    assert robot.hold()
    _hold(robot, 3000)
    robot.reset()
    assert robot.hold()  # a reset starts counting again


def test_a_state_set_by_someone_else_ends_the_rest(home_robot):
    """Teach mode steps the physics itself and sets `robot.state`: the rest must not outlive it."""
    robot = home_robot
    _hold(robot, REST_TICKS + 10)
    robot.sim.step(robot.controller.torques)
    robot.state = robot.sim.measure()
    assert robot.hold()
