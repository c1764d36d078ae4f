"""Teach mode: compliance without drift, the guide's spring and lag, smooth entry and exit,
joint limits, the recording rate, and teach mode excluding execution."""

from __future__ import annotations

import numpy as np
import pytest

from sim import quaternion as quat
from sim.guide import GuidePath, GuideSpring, path_through, slerp
from sim.teach import Recording, TeachMode, TeachPhase
from sim.world import JOINT_POSITION_LIMITS

DRIFT_ATOL = 0.005  # m in 10 s without a guide (the target)
TORQUE_STEP_ATOL = 1.0 + 1e-9  # Nm per 1 ms tick = the Panda's 1000 Nm/s
LAG_SLACK = 0.004  # m beyond the stated steady-state lag, for the start of each leg
SPEED = 0.1  # m/s
ANGULAR_SPEED = 0.5  # rad/s
BENT = np.array([0.4, -0.5, 0.0, -2.2, 0.0, 1.8, 0.9])  # rad, a posture besides home
HAND_DOWN = (1.0, 0.0, 0.0, 0.0)  # (x, y, z, w): a half turn about x


def _leave(teach: TeachMode) -> None:
    teach.leave()
    while teach.robot.teach is not None:
        teach.step()


@pytest.fixture
def taught(robot):
    robot.reset(BENT)
    for _ in range(100):
        robot.tick()
    teach = TeachMode(robot)
    yield teach
    if robot.teach is not None:
        _leave(teach)


@pytest.mark.timeout(60)
def test_no_guide_drifts_less_than_5mm_in_10s(taught):
    robot = taught.robot
    start = robot.state.tool_position.copy()
    for _ in range(10_000):
        taught.step()
    assert taught.phase is TeachPhase.TEACHING
    drift = np.linalg.norm(robot.state.tool_position - start)
    assert drift < DRIFT_ATOL, f"drifted {drift * 1e3:.2f} mm"


@pytest.mark.timeout(60)
def test_recorded_path_follows_the_guide_within_the_spring_lag(taught):
    robot = taught.robot
    for _ in range(300):  # past the entry blend
        taught.step()
    start = robot.state.pose
    goal = start.copy()
    goal[:3] += [0.08, 0.12, -0.1]
    goal[3:] = quat.multiply(start[3:], quat.from_rotation_vector(np.array([0, 0, 1.2])))
    path = path_through(np.array([start, goal]), SPEED, ANGULAR_SPEED, settle_s=0.5)
    taught.guide(path)
    recording = Recording(100)
    t0 = robot.sim.time
    while taught.guide_remaining_s > 0:
        taught.step()
        recording.add(robot.state)
    lag_m, lag_rad = taught.spring.lag(SPEED, ANGULAR_SPEED, taught.gains.damping,
                                       taught.gains.rotational_damping)
    # the recording's clock starts at the first tick after the guide began
    offset = robot.sim.time - t0 - recording.times[-1]
    guided = np.array([path.at(t + offset)[0] for t in recording.times])
    dp = np.linalg.norm(recording.poses[:, :3] - guided[:, :3], axis=1)
    do = quat.angle_between(recording.poses[:, 3:], guided[:, 3:])
    assert dp.max() < lag_m + LAG_SLACK, f"position lag {dp.max() * 1e3:.1f} mm"
    assert do.max() < 2 * lag_rad + np.radians(2), f"orientation lag {np.degrees(do.max()):.1f} deg"
    assert np.linalg.norm(recording.poses[-1, :3] - goal[:3]) < 0.003
    assert not np.allclose(recording.poses, guided)  # the measured pose, not the guide's


@pytest.mark.timeout(60)
def test_entry_and_exit_are_smooth(robot):
    """Entered while impedance holds the robot (still settling from a motion), left while
    the hand moves, pulled by the guide: the commanded torque (motors) and the total torque
    (motors and the guide) change by a tenth of the rate limit per tick at most; no jump.
    (For scale: Ruckig braking the impedance reference from 0.1 m/s steps 0.57 Nm.)"""
    robot.reset()
    for _ in range(300):
        robot.tick(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.3]))  # moving
    for _ in range(150):
        robot.tick()  # braking to hold: where a teach session may begin
    motor, total = [], []
    previous = robot.controller.torques.copy(), robot.controller.torques.copy()

    def record(guide=None, count=True):
        nonlocal previous
        now = robot.controller.torques.copy()
        with_guide = now if guide is None else now + robot.state.jacobian.T @ guide
        if count:  # entry and exit; not the guide's own start
            motor.append(np.abs(now - previous[0]).max())
            total.append(np.abs(with_guide - previous[1]).max())
        previous = now, with_guide

    teach = TeachMode(robot)
    for _ in range(300):
        teach.step()
        record(teach.guide_wrench)
    start = robot.state.pose
    goal = start + np.r_[0.1, 0.1, 0.0, 0, 0, 0, 0]
    teach.guide(path_through(np.array([start, goal]), SPEED, ANGULAR_SPEED))
    for _ in range(800):
        teach.step()
        record(teach.guide_wrench, count=False)
    teach.leave()  # mid-motion, pulled by the guide
    while robot.teach is not None:
        teach.step()
        record(teach.guide_wrench)
    for _ in range(300):
        robot.tick()
        record()
    assert max(motor) < 0.1 * TORQUE_STEP_ATOL, f"motor torque step {max(motor):.3f} Nm"
    assert max(total) < 0.1 * TORQUE_STEP_ATOL, f"total torque step {max(total):.3f} Nm"


def test_execution_and_teach_exclude_each_other(robot):
    robot.reset()
    teach = TeachMode(robot)
    with pytest.raises(RuntimeError, match="teach mode"):
        robot.tick()
    with pytest.raises(RuntimeError, match="already in teach mode"):
        TeachMode(robot)
    _leave(teach)
    assert teach.phase is TeachPhase.OFF
    robot.tick()  # impedance again


@pytest.mark.timeout(60)
def test_joint_limits_are_respected_when_pulled_past_them(robot):
    robot.reset()
    teach = TeachMode(robot)
    start = robot.state.pose
    far = start.copy()  # turning the hand 170 deg about its axis runs joint 7 into its limit
    far[3:] = quat.multiply(start[3:], quat.from_rotation_vector(np.array([0, 0, 2.9])))
    teach.guide(GuidePath(np.array([start, far]), np.array([0.0, 2.0])))
    worst = -np.inf
    for _ in range(4000):
        teach.step()
        q = robot.state.joint_positions
        worst = max(worst, float(np.max(np.maximum(JOINT_POSITION_LIMITS[0] - q,
                                                   q - JOINT_POSITION_LIMITS[1]))))
    _leave(teach)
    assert worst < -0.01, f"a joint came within {-worst:.3f} rad of its limit"


def test_recording_rate_and_its_range(robot):
    with pytest.raises(ValueError, match="rate_hz"):
        Recording(0.5)
    with pytest.raises(ValueError, match="rate_hz"):
        Recording(101)
    robot.reset()
    teach = TeachMode(robot)
    rec = Recording(10)
    for _ in range(1000):
        teach.step()
        rec.add(robot.state)
    _leave(teach)
    assert len(rec) == 10
    np.testing.assert_allclose(np.diff(rec.times), 0.1, atol=1e-9)


def test_spring_is_bounded_and_path_interpolates():
    spring = GuideSpring()
    p, q = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
    far = np.array([1.0, 0, 0, 1.0, 0, 0, 0])  # 1 m and a half turn away
    w = spring.wrench(p, q, np.zeros(6), far, np.zeros(6))
    assert np.linalg.norm(w[:3]) == pytest.approx(30.0)
    assert np.linalg.norm(w[3:]) == pytest.approx(3.0)
    a = np.array([0, 0, 0, 0, 0, 0, 1.0])
    b = np.array([1.0, 0, 0, *slerp(a[3:], quat.from_rotation_vector(np.array([0, 0, 1.0])), 1)])
    path = GuidePath(np.array([a, b]), np.array([0.0, 2.0]))
    pose, twist = path.at(1.0)
    np.testing.assert_allclose(pose[:3], [0.5, 0, 0])
    assert quat.angle_between(pose[3:], quat.from_rotation_vector(np.array([0, 0, 0.5]))) < 1e-6
    np.testing.assert_allclose(twist, [0.5, 0, 0, 0, 0, 0.5], atol=1e-12)
    with pytest.raises(ValueError, match="times"):
        GuidePath(np.array([a, b]), np.array([0.0, 0.0]))


def test_a_path_through_waypoints_starts_and_stops_at_rest_within_the_speed():
    """What `TeachSession.guide_along` asks for: the simulator moves through the waypoints."""
    a = np.array([0.4, 0.0, 0.3, *HAND_DOWN])
    b = np.array([0.5, 0.1, 0.3, *HAND_DOWN])
    path = path_through(np.array([a, b]), 0.1, 0.5, settle_s=0.5)
    poses, times = path.poses, path.times
    speeds = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1) / np.diff(times)
    assert speeds.max() <= 0.1 + 1e-9
    assert speeds[0] < 0.03 and speeds[-2] < 0.03 and speeds[-1] == 0  # eased, then held
    np.testing.assert_allclose(poses[-1], b)
    assert times[-1] == pytest.approx(1.5 * np.linalg.norm(b[:3] - a[:3]) / 0.1 + 0.5)
