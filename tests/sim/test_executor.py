"""The executor on the real PyBullet Panda with the geodesic skill (an in-process source)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from sim import (
    HOME_JOINTS,
    Clock,
    ExecutionStatus,
    Executor,
    ExecutorOptions,
    FunctionSource,
    ThreadedSource,
    validate_goal,
)
from sim import quaternion as quat

POSITION_ATOL = 0.01  # m, the executor's default success tolerance
ORIENTATION_ATOL = np.radians(2.0)  # rad
JERK_REL = 1e-9  # relative slack on the jerk limit (float rounding)
PATH_DEPARTURE = 0.01  # m, a pushed path differs from the unperturbed one by at least this
HOLD_ATOL = 0.005  # m, drift of a robot holding after its source fell silent

DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # tool z axis pointing down (the home orientation)
GOAL = np.concatenate(([0.45, 0.15, 0.35],
                       quat.multiply(quat.from_rotation_vector([0.35, 0.0, 0.0]),
                                     quat.multiply(quat.from_rotation_vector([0.0, 0.0, 0.8]),
                                                   DOWN))))
STARTS = {  # joint offsets from home (rad); the tool starts 0.15-0.33 m, 36-111 deg from the goal
    "home": np.zeros(7),
    "right": np.array([0.5, 0.2, 0.0, -0.1, 0.0, 0.2, -0.8]),
    "high": np.array([-0.4, -0.1, 0.3, 0.3, 0.2, -0.2, 1.0]),
}


def errors(pose, goal):
    return np.linalg.norm(pose[:3] - goal[:3]), quat.angle_between(pose[3:], goal[3:])


def assert_converged(ex, goal, where=""):
    ep, eo = errors(ex.robot.state.pose, goal)
    assert ex.status is ExecutionStatus.SUCCEEDED, (where, ex.status, ex.reason)
    assert ep < POSITION_ATOL and eo < ORIENTATION_ATOL, (where, ep, np.degrees(eo))


def assert_jerk_within_limits(ex):
    lim = ex.robot.limits
    jl, ja = ex.peak_jerk
    assert jl <= lim.linear_jerk * (1 + JERK_REL) and ja <= lim.angular_jerk * (1 + JERK_REL)
    jerk = ex.records().jerk
    assert np.linalg.norm(jerk[:, :3], axis=1).max() == pytest.approx(jl)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("start", list(STARTS))
def test_converges_from_several_starts(robot, skill, start):
    attractor, velocity = skill
    robot.reset(HOME_JOINTS + STARTS[start])
    ex = Executor(robot, FunctionSource(velocity), GOAL, attractor)
    assert ex.status is ExecutionStatus.ACCEPTED
    ex.run()
    assert_converged(ex, GOAL, start)
    assert_jerk_within_limits(ex)
    rec = ex.records()
    assert len(rec.time) == ex.ticks == ex.answers  # one query per tick by default
    assert ex.feedback().status is ExecutionStatus.SUCCEEDED


@pytest.mark.timeout(60)
def test_goal_shift_converges_to_the_new_goal(home_robot, skill):
    attractor, velocity = skill
    ex = Executor(home_robot, FunctionSource(velocity), GOAL, attractor)
    for _ in range(500):
        ex.step()
    new_goal = np.concatenate(([0.35, -0.2, 0.45],
                               quat.multiply(quat.from_rotation_vector([0.0, 0.0, -0.6]), DOWN)))
    ex.shift_goal(new_goal)
    ex.run()
    assert_converged(ex, new_goal, "after shift")
    np.testing.assert_allclose(ex.goal, new_goal)
    assert_jerk_within_limits(ex)
    # The commanded twist stays continuous through the shift: |change per tick| <= a_max dt.
    lim, dt = home_robot.limits, home_robot.time_step
    dv = np.diff(ex.records().twist, axis=0)
    assert np.linalg.norm(dv[:, :3], axis=1).max() <= lim.linear_acceleration * dt * (1 + 1e-6)
    assert np.linalg.norm(dv[:, 3:], axis=1).max() <= lim.angular_acceleration * dt * (1 + 1e-6)


@pytest.mark.timeout(60)
def test_push_during_motion_gives_a_new_path_and_converges(robot, skill):
    attractor, velocity = skill
    paths = []
    for push in (False, True):
        robot.reset()
        ex = Executor(robot, FunctionSource(velocity), GOAL, attractor)
        for _ in range(300):
            ex.step()
        if push:
            robot.sim.apply_wrench([0.0, 0.0, 30.0], [0.0, 0.0, 0.0], 0.2)  # N, s
        ex.run()
        assert_converged(ex, GOAL, f"push={push}")
        paths.append(ex.records().measured[:, :3])
    n = min(len(p) for p in paths)
    departure = np.linalg.norm(paths[0][:n] - paths[1][:n], axis=1)
    assert departure.max() > PATH_DEPARTURE
    # No snap back: 0.3 s after the push ended the paths still differ.
    assert departure[800] > 0.3 * PATH_DEPARTURE, departure[800]  # measured: 19 mm peak, 7 mm


@pytest.mark.timeout(30)
def test_realtime_silent_source_brakes_holds_and_aborts(home_robot, skill):
    attractor, velocity = skill
    opts = ExecutorOptions(clock=Clock.REALTIME)
    with ThreadedSource(velocity) as source:
        ex = Executor(home_robot, source, GOAL, attractor, options=opts)
        for _ in range(300):
            ex.step()
        moving = np.linalg.norm(home_robot.state.tool_twist[:3])
        assert moving > 0.03, moving  # m/s
        source.paused.set()  # the skill server stops answering
        silent_tick = ex.ticks
        ex.run()
    assert ex.status is ExecutionStatus.ABORTED and "silent" in ex.reason, ex.reason
    rec = ex.records()
    speed = np.linalg.norm(rec.twist, axis=1)
    stopped = np.flatnonzero(speed[silent_tick:] == 0.0)
    assert stopped.size, "the commanded twist never reached zero"
    t_stop = silent_tick + stopped[0]
    # Braked within Ruckig's limits (jerk: peak; acceleration: difference of the twist).
    assert_jerk_within_limits(ex)
    lim, dt = home_robot.limits, home_robot.time_step
    dv = np.diff(rec.twist[silent_tick:], axis=0) / dt
    assert np.linalg.norm(dv[:, :3], axis=1).max() <= lim.linear_acceleration * (1 + 1e-6)
    # Stops within the stale time + braking time, then holds.
    assert (t_stop - silent_tick) * dt < opts.stale_after_s + 0.2 + 0.1  # s (0.1: thread slack)
    hold = rec.measured[t_stop:, :3]
    assert np.linalg.norm(hold - hold[0], axis=1).max() < HOLD_ATOL
    # Ends about abort_after_s after the last answer (sim time <= wall time).
    assert (ex.ticks - silent_tick) * dt <= opts.abort_after_s + 0.1


@pytest.mark.timeout(30)
def test_realtime_source_that_comes_back_lets_the_execution_go_on(home_robot, skill):
    attractor, velocity = skill
    goal = np.concatenate((home_robot.state.tool_position + [0.05, 0.05, -0.03], DOWN))
    with ThreadedSource(velocity, latency_s=0.002) as source:
        ex = Executor(home_robot, source, goal, attractor,
                      options=ExecutorOptions(clock=Clock.REALTIME, timeout_s=10.0))
        for _ in range(200):
            ex.step()
        source.paused.set()
        for _ in range(300):  # 0.3 s of silence: brakes, holds, does not abort
            ex.step()
        assert ex.status is ExecutionStatus.EXECUTING
        source.paused.clear()
        ex.run()
    assert_converged(ex, goal, "after silence")


@pytest.mark.timeout(30)
def test_lockstep_is_reproducible_and_async_source_fits(robot, skill):
    attractor, velocity = skill
    runs = []
    for make in (lambda: FunctionSource(velocity), lambda: FunctionSource(velocity),
                 lambda: ThreadedSource(velocity)):
        robot.reset()
        source = make()
        opts = ExecutorOptions(query_period_s=0.005)
        ex = Executor(robot, source, GOAL, attractor, options=opts)
        for _ in range(1000):
            ex.step()
        if isinstance(source, ThreadedSource):
            source.close()
        assert ex.answers == 200  # every 5 ticks
        runs.append(ex.records().measured)
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_allclose(runs[0], runs[2], atol=1e-12)  # lock-step: the same answers


def test_cancel_from_another_thread(home_robot, skill):
    attractor, velocity = skill
    ex = Executor(home_robot, FunctionSource(velocity), GOAL, attractor)
    for _ in range(100):
        ex.step()
    t = threading.Thread(target=ex.cancel)
    t.start()
    t.join()
    assert ex.step() is ExecutionStatus.CANCELED and ex.status.terminal
    for _ in range(400):  # idle: the robot brakes to a hold
        home_robot.tick()
    np.testing.assert_allclose(home_robot.reference.twist, 0.0, atol=1e-12)


def test_options_are_validated():
    assert ExecutorOptions(clock="realtime").clock is Clock.REALTIME
    with pytest.raises(ValueError, match="clock must be one of"):
        ExecutorOptions(clock="fast")
    with pytest.raises(ValueError, match="stale_after_s"):
        ExecutorOptions(stale_after_s=-1.0)


def test_timeout_aborts(home_robot, skill):
    attractor, velocity = skill
    ex = Executor(home_robot, FunctionSource(velocity), GOAL, attractor,
                  options=ExecutorOptions(timeout_s=0.1))
    assert ex.run() is ExecutionStatus.ABORTED and "timeout" in ex.reason
    assert ex.ticks == pytest.approx(100, abs=2)


def test_invalid_answer_aborts(home_robot, skill):
    attractor, _ = skill
    ex = Executor(home_robot, FunctionSource(lambda x: np.full(7, np.nan)), GOAL, attractor)
    assert ex.run() is ExecutionStatus.ABORTED and "invalid velocity" in ex.reason


BAD_GOALS = {
    "not a unit quaternion": (np.array([0.4, 0.0, 0.4, 0.0, 0.0, 0.0, 2.0]), "unit quaternion"),
    "NaN": (np.concatenate(([0.4, np.nan, 0.4], DOWN)), "NaN"),
    "beyond reach": (np.concatenate(([1.2, 0.0, 0.4], DOWN)), "outside the workspace.*reach"),
    "below the floor": (np.concatenate(([0.5, 0.0, 0.01], DOWN)), "outside the workspace.*floor"),
    "in the base": (np.concatenate(([0.05, 0.0, 0.3], DOWN)), "outside the workspace.*closer"),
    "wrong shape": (np.zeros(6), "7 values"),
}


@pytest.mark.parametrize("case", list(BAD_GOALS))
def test_bad_goals_are_refused_with_the_reason(robot, skill, case):
    attractor, velocity = skill
    goal, reason = BAD_GOALS[case]
    with pytest.raises(ValueError, match=reason):
        Executor(robot, FunctionSource(velocity), goal, attractor)
    ex = Executor(robot, FunctionSource(velocity), GOAL, attractor)
    with pytest.raises(ValueError, match=reason):
        ex.shift_goal(goal)
    with pytest.raises(ValueError, match=reason):
        validate_goal(goal, ex.options.workspace)


@pytest.mark.timeout(60)
def test_pipelined_lockstep_converges_reproducibly_one_period_behind(robot, skill):
    """With ``pipeline`` the physics steps while the query travels: each answer is used one
    query period later. It still waits for every answer (reproducible) and still converges."""
    attractor, velocity = skill
    runs = []
    for make in (lambda: FunctionSource(velocity),
                 lambda: ThreadedSource(velocity, latency_s=2e-4)):
        robot.reset()
        source = make()
        ex = Executor(robot, source, GOAL, attractor, options=ExecutorOptions(pipeline=True))
        status = ex.run()
        if isinstance(source, ThreadedSource):
            source.close()
        assert status is ExecutionStatus.SUCCEEDED, ex.reason
        assert_converged(ex, GOAL, "pipelined")
        assert_jerk_within_limits(ex)
        assert ex.answers == ex.ticks - 1  # the last query's answer is never needed
        runs.append(ex.records().measured)
    # the same answers, whatever their delay
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-12)


class _OutOfOrderSource:
    """Answers each query from a thread of its own after a random delay, so that a later
    query often answers before an earlier one; `poll_next` waits for the oldest."""

    def __init__(self, fn, seed: int = 0):
        self._fn = fn
        self._rng = np.random.default_rng(seed)
        self._pending: list[tuple[threading.Event, list]] = []

    def submit(self, x):
        done, slot = threading.Event(), []
        delay = float(self._rng.uniform(0.0, 1e-3))

        def answer():
            time.sleep(delay)
            slot.append(np.asarray(self._fn(np.array(x)), dtype=float))
            done.set()

        threading.Thread(target=answer, daemon=True).start()
        self._pending.append((done, slot))

    def poll(self, timeout=0.0):
        raise AssertionError("a pipeline of depth 2 must take its answers in order")

    def poll_next(self, timeout=0.0):
        done, slot = self._pending.pop(0)
        return slot[0] if done.wait(timeout) else None


@pytest.mark.timeout(90)
def test_a_deeper_pipeline_takes_its_answers_in_order_and_converges(robot, skill):
    """``pipeline_depth=2``: two queries travel while the physics steps, each answer is used
    two query periods late, and the run is the same whichever answer arrives first."""
    attractor, velocity = skill
    options = ExecutorOptions(pipeline=True, pipeline_depth=2)
    runs = []
    for source in (FunctionSource(velocity), _OutOfOrderSource(velocity)):
        robot.reset()
        ex = Executor(robot, source, GOAL, attractor, options=options)
        assert ex.run() is ExecutionStatus.SUCCEEDED, ex.reason
        assert_converged(ex, GOAL, "pipelined, depth 2")
        assert_jerk_within_limits(ex)
        assert ex.answers == ex.ticks - 2  # the last two answers are never needed
        runs.append(ex.records().measured)
    np.testing.assert_array_equal(runs[0], runs[1])
    with ThreadedSource(velocity) as newest_only, pytest.raises(ValueError,
                                                                 match="answers in order"):
        Executor(robot, newest_only, GOAL, attractor, options=options)
    with pytest.raises(ValueError, match="pipeline_depth"):
        ExecutorOptions(pipeline=True, pipeline_depth=5)
