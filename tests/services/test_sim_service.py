"""The simulator service and the skill server as real processes, driven by the client."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from clients import InvalidRequest, Pose, SkillClient, SkillNotFound
from sim import Limits
from tests.conftest import REPO

STARTUP_TIMEOUT = 90.0  # s
POSITION_ATOL = 0.01  # m
ORIENTATION_ATOL = math.radians(2.0)  # rad
HOLD_ATOL = 0.005  # m, drift allowed while holding after the skill server died
DOWN = (1.0, 0.0, 0.0, 0.0)  # hand pointing down, (x, y, z, w)
GOAL = Pose((0.45, 0.15, 0.35), DOWN)
LIMITS = Limits()

# Start postures (rad) besides home: the arm turned and bent.
STARTS = [
    None,
    [0.4, -0.5, 0.0, -2.2, 0.0, 1.8, 0.9],
    [-0.5, 0.1, 0.2, -1.9, -0.1, 2.0, 0.3],
]


@pytest.fixture(scope="module")
def stack(module_stack):
    env, procs = module_stack
    server = procs.start("serve", "skill-server", name="skill-server")
    procs.start("serve", "sim", "--clock", "lockstep", name="sim")
    client = SkillClient(config=env["RSDS_ZENOH_CONFIG"], prefix=env["RSDS_PREFIX"], timeout=10.0)
    client.wait_for("skill_server", "sim", timeout=STARTUP_TIMEOUT)
    yield client, procs, server
    client.close()


def execute(client, goal, start=None, **kw):
    client.reset(start)
    return client.execute("geodesic", goal, timeout=kw.pop("timeout", 20.0), **kw)


@pytest.mark.parametrize("start", STARTS, ids=["home", "turned", "bent"])
def test_converges_from_several_starts(stack, start):
    client, _, _ = stack
    result = execute(client, GOAL, start).result(timeout=120)
    assert result.succeeded, result
    assert result.position_error < POSITION_ATOL and result.orientation_error < ORIENTATION_ATOL
    assert result.model_version == 1


def test_shipped_learned_skill_converges(stack):
    """The trained grasp skill (RSDS on R3xS3, skills/shipped) drives the robot to its goal."""
    client, _, _ = stack
    assert "grasp" in [s.name for s in client.skills()]
    client.reset()
    goal = Pose((0.5, 0.1, 0.3), DOWN)
    result = client.execute("grasp", goal, timeout=30.0).result(timeout=180)
    assert result.succeeded, result
    assert result.position_error < POSITION_ATOL and result.orientation_error < ORIENTATION_ATOL


def test_converges_to_a_shifted_goal_without_retraining(stack):
    client, _, _ = stack
    run = execute(client, GOAL)
    new_goal = Pose((0.5, -0.15, 0.3), (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
    deadline = time.monotonic() + 60
    while (run.feedback is None or run.feedback.time < 0.5) and time.monotonic() < deadline:
        time.sleep(0.01)
    run.shift_goal(new_goal)
    result = run.result(timeout=120)
    assert result.succeeded, result
    final = result.final_pose
    assert np.linalg.norm(np.subtract(final.position, new_goal.position)) < POSITION_ATOL
    assert abs(np.dot(final.orientation, new_goal.orientation)) > math.cos(ORIENTATION_ATOL / 2)


def test_push_leads_to_a_new_path_and_still_converges(stack):
    client, _, _ = stack
    plain = execute(client, GOAL).result(timeout=120, records=True)
    run = execute(client, GOAL)
    deadline = time.monotonic() + 60
    while (run.feedback is None or run.feedback.time < 0.4) and time.monotonic() < deadline:
        time.sleep(0.005)
    client.perturb(force=(0.0, 0.0, 30.0), duration=0.2)
    pushed = run.result(timeout=120, records=True)
    assert plain.succeeded and pushed.succeeded, (plain, pushed)
    # compare the two tool paths at equal times: the pushed one departs (no snap back) ...
    t = pushed.records["time"].reshape(-1)
    t_plain = plain.records["time"].reshape(-1)
    a = np.array([np.interp(t, t_plain, plain.records["measured"][:, i]) for i in range(3)]).T
    deviation = np.linalg.norm(pushed.records["measured"][:, :3] - a, axis=1)
    assert deviation.max() > 0.01, f"the push moved the tool by only {deviation.max() * 1e3:.1f} mm"
    # ... and the commanded jerk stays within the configured limits throughout
    for rec in (plain.records, pushed.records):
        jerk = rec["jerk"]
        assert np.linalg.norm(jerk[:, :3], axis=1).max() <= LIMITS.linear_jerk * (1 + 1e-6)
        assert np.linalg.norm(jerk[:, 3:], axis=1).max() <= LIMITS.angular_jerk * (1 + 1e-6)


@pytest.mark.parametrize(
    "goal, words",
    [
        ([0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.5], "unit quaternion"),
        ([0.4, float("nan"), 0.3, 1.0, 0.0, 0.0, 0.0], "NaN"),
        ([2.0, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0], "outside the workspace"),
    ],
    ids=["non-unit quaternion", "NaN", "outside the workspace"],
)
def test_bad_goals_are_refused_with_a_reason(stack, goal, words):
    client, _, _ = stack
    # the client's own Pose check refuses some early; the raw request must be refused by the
    # service too
    msg = {"skill": "geodesic", "goal": goal}
    with pytest.raises(InvalidRequest, match=words):
        client._request(client.keys.robot("panda", "execute"), msg, 5.0)


def test_unknown_skill_is_refused(stack):
    client, _, _ = stack
    with pytest.raises(SkillNotFound, match="no_such_skill"):
        client.execute("no_such_skill", GOAL)


def test_bad_perturbation_is_refused(stack):
    client, _, _ = stack
    with pytest.raises(InvalidRequest, match="200 N"):
        client.perturb(force=(1000.0, 0, 0))
    with pytest.raises(InvalidRequest, match="3 finite"):
        client.perturb(force=(1.0, 0))


def wait_sim_time(run, seconds, timeout=60):
    deadline = time.monotonic() + timeout
    while (run.feedback is None or run.feedback.time < seconds) and time.monotonic() < deadline:
        time.sleep(0.005)


def test_feedback_cancel_and_preemption(stack):
    client, _, _ = stack
    run = execute(client, GOAL, clock="realtime")
    wait_sim_time(run, 0.6)
    first = execute_no_reset(client, Pose((0.5, -0.1, 0.3), DOWN))  # preempts `run`
    old = run.result(timeout=10)
    assert old.status == "canceled" and "preempted" in old.reason, old
    # feedback of the running goal arrives at >= 10 Hz (wall clock, real-time execution)
    t0 = time.monotonic()
    wait_sim_time(first, 0.4)
    n0 = len(first.history)
    time.sleep(0.5)
    assert len(first.history) - n0 >= 5, "fewer than 10 feedback messages per second"
    fb = first.feedback
    assert fb.status == "executing" and fb.position_error > 0 and fb.model_version == 1
    first.cancel()
    result = first.result(timeout=10)
    assert result.status == "canceled" and result.position_error > POSITION_ATOL
    with pytest.raises(InvalidRequest, match="has ended"):
        first.shift_goal(GOAL)
    assert time.monotonic() - t0 < 30


def execute_no_reset(client, goal):
    return client.execute("geodesic", goal, timeout=20.0, clock="realtime")


@pytest.mark.parametrize("variable, value, says", [
    ("RSDS_PIPELINE_DEPTH", "two", "argument --pipeline-depth: invalid int value: 'two'"),
    ("RSDS_PIPELINE_DEPTH", "9", "--pipeline-depth must be in [1, 4]"),
    ("RSDS_QUERY_PERIOD", "fast", "argument --query-period: invalid float value: 'fast'"),
])
def test_a_bad_setting_in_the_environment_is_a_usage_error(zenoh_env, variable, value, says):
    env = dict(zenoh_env, **{variable: value})
    out = subprocess.run([sys.executable, "-m", "apps.cli", "serve", "sim"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and says in out.stderr, out.stderr[-2000:]
    assert "Traceback" not in out.stderr


def test_camera_snapshot(stack):
    client, _, _ = stack
    image = client.camera(64, 48)
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8 and image.std() > 1.0


def test_skill_server_killed_mid_execution_robot_brakes_and_holds(stack, module_stack):
    """Run last in this module: it kills the module's skill server."""
    client, procs, server = stack
    run = execute(client, Pose((0.45, -0.25, 0.3), DOWN), clock="realtime", timeout=30.0)
    deadline = time.monotonic() + 30
    while (run.feedback is None or run.feedback.time < 0.6) and time.monotonic() < deadline:
        time.sleep(0.005)
    procs.stop(server, sig=9)
    result = run.result(timeout=30, records=True)
    assert result.status == "aborted" and "silent" in result.reason, result
    rec = result.records
    jerk = rec["jerk"]
    assert np.linalg.norm(jerk[:, :3], axis=1).max() <= LIMITS.linear_jerk * (1 + 1e-6)
    # the robot holds: over the last 0.5 s of the execution it moved less than HOLD_ATOL
    t = rec["time"].reshape(-1)
    tail = rec["measured"][t > t[-1] - 0.5, :3]
    assert np.linalg.norm(tail - tail[-1], axis=1).max() < HOLD_ATOL
    # and it keeps holding after the abort
    p0 = np.array(client.state()["pose"].position)
    time.sleep(0.5)
    p1 = np.array(client.state()["pose"].position)
    assert np.linalg.norm(p1 - p0) < HOLD_ATOL
