"""Teach and record over Zenoh: the simulator service (real process, lock-step clock) driven by
the client's teach session, and every refusal of bad input naming its field."""

from __future__ import annotations

import numpy as np
import pytest

from clients import Demonstration, InvalidRequest, Pose, SkillClient, SkillNotFound
from tests.services.trainer_helpers import STARTUP_TIMEOUT

DOWN = (1.0, 0.0, 0.0, 0.0)
RATE_HZ = 10.0
FOLLOW_ATOL = 0.012  # m: the spring's lag at 0.1 m/s (5 mm) plus the start of each leg


@pytest.fixture(scope="module")
def stack(module_stack):
    env, procs = module_stack
    procs.start("serve", "skill-server", name="skill-server")
    procs.start("serve", "sim", "--clock", "lockstep", name="sim")
    client = SkillClient(config=env["RSDS_ZENOH_CONFIG"], prefix=env["RSDS_PREFIX"], timeout=10.0)
    client.wait_for("skill_server", "sim", timeout=STARTUP_TIMEOUT)
    yield client
    client.close()


@pytest.fixture
def client(stack):
    stack.reset()
    return stack


def waypoints(client):
    start = client.state()["pose"].as_array()
    mid = start + np.r_[0.05, 0.1, -0.05, 0, 0, 0, 0]
    end = np.r_[start[:3] + [0.1, 0.15, -0.12], np.sqrt(0.5), np.sqrt(0.5), 0, 0]
    return np.array([start, mid, end])


@pytest.mark.timeout(120)
def test_records_the_measured_pose_along_the_guide(client):
    path = waypoints(client)
    with client.teach(robot="panda", rate_hz=RATE_HZ, task="test") as rec:
        duration = rec.guide_along(path, speed=0.1)
        demo = rec.demonstration()
    assert isinstance(demo, Demonstration)
    assert demo.robot == "panda" and demo.task == "test" and demo.rate_hz == RATE_HZ
    assert demo.started.endswith("+00:00")
    np.testing.assert_allclose(np.diff(demo.times), 1 / RATE_HZ, atol=1e-6)
    assert abs(demo.times[-1] - duration) < 0.5  # entry blend and the rounding of samples
    assert np.linalg.norm(demo.poses[-1, :3] - path[-1, :3]) < 0.005
    assert abs(abs(demo.poses[-1, 3:] @ path[-1, 3:]) - 1) < 1e-3
    # near the polyline of the guide throughout (the measured pose lags, never leaves it)
    seg = [np.linspace(a[:3], b[:3], 200) for a, b in zip(path[:-1], path[1:], strict=True)]
    line = np.vstack(seg)
    dist = np.min(np.linalg.norm(demo.poses[:, None, :3] - line[None], axis=2), axis=1)
    assert dist.max() < FOLLOW_ATOL, f"{dist.max() * 1e3:.1f} mm off the guide's path"
    # the robot holds where it was left, under impedance again: an execution may start
    run = client.execute("geodesic", Pose((0.45, 0.1, 0.35), DOWN), timeout=20)
    assert run.result(timeout=120).succeeded


@pytest.mark.timeout(60)
def test_teach_and_execution_exclude_each_other(client):
    run = client.execute("geodesic", Pose((0.45, 0.1, 0.35), DOWN), timeout=20)
    with pytest.raises(InvalidRequest, match="executing goal"):
        client.teach()
    run.cancel()
    run.result(timeout=30)
    with client.teach() as rec:
        with pytest.raises(InvalidRequest, match="teach mode"):
            client.execute("geodesic", Pose((0.45, 0.1, 0.35), DOWN))
        rec.guide(client.state()["pose"], hold=0.5)


@pytest.mark.timeout(60)
def test_bad_input_names_the_field_and_loses_nothing(client):
    for rate in (0.5, 101.0):
        with pytest.raises(InvalidRequest, match="rate_hz"):
            client.teach(rate_hz=rate)
    with pytest.raises(SkillNotFound, match="unknown teach session"):
        client._transport.request(client.keys.teach("panda", "nosuchsession", "stop"), {})
    rec = client.teach(rate_hz=RATE_HZ)
    home = client.state()["pose"].as_array()
    with pytest.raises(InvalidRequest, match="recording: [01] sample"):
        rec.demonstration()
    off = home.copy()
    off[:3] = [2.0, 0.0, 0.5]
    with pytest.raises(InvalidRequest, match="guide poses\\[\\d+\\].*outside the workspace"):
        rec.guide_along([home, off], speed=0.1)
    bad_q = home.copy()
    bad_q[3:] = [1.0, 1.0, 0.0, 0.0]
    with pytest.raises(InvalidRequest, match="poses\\[1\\].*unit quaternion"):
        rec.guide_along([home, bad_q], speed=0.1)  # refused by the client
    guide_key = client.keys.robot("panda", "guide")
    with pytest.raises(InvalidRequest, match="guide pose orientation is not a unit quaternion"):
        client._transport.request(guide_key, {"teach_id": rec.id, "pose": bad_q.tolist()})
    with pytest.raises(InvalidRequest, match="times"):
        client._transport.request(guide_key, {"teach_id": rec.id, "poses": [home.tolist()] * 2,
                                              "times": [0.0, 0.0]})
    rec.guide_along([home, home + np.r_[0.05, 0, 0, 0, 0, 0, 0]], speed=0.1)
    demo = rec.demonstration()  # the session survived every refusal
    assert len(demo.times) >= 5
    with pytest.raises(InvalidRequest, match="has ended"):
        rec.guide(home)


@pytest.mark.timeout(120)
def test_rsds_teach_records_a_demonstration_file(stack, module_stack, tmp_path):
    import subprocess
    import sys

    from services.trainer.demofile import load_demos, read_metadata
    from tests.conftest import REPO

    env, _ = module_stack
    stack.reset()
    start = stack.state()["pose"].as_array()
    wp = tmp_path / "waypoints.csv"
    np.savetxt(wp, [start + np.r_[0.05, 0.05, 0, 0, 0, 0, 0],
                    start + np.r_[0.1, 0.0, -0.05, 0, 0, 0, 0]], delimiter=",")
    out = tmp_path / "wave.npz"
    done = subprocess.run([sys.executable, "-m", "apps.cli", "teach", "wave", "--waypoints",
                           str(wp), "--demos", "2", "--out", str(out)], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=110)
    assert done.returncode == 0, done.stderr[-2000:]
    manifold, demos = load_demos(out)
    assert manifold["type"] == "product" and len(demos) == 2
    for poses, times in demos:  # recordings: poses and times, no velocities
        assert poses.shape[1] == 7 and times.ndim == 1 and len(times) == len(poses)
    meta = read_metadata(out)
    assert meta["robot"] == "panda" and meta["task"] == "wave" and meta["rate_hz"] == 10.0
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n")
    done = subprocess.run([sys.executable, "-m", "apps.cli", "teach", "x", "--waypoints",
                           str(bad)], env=env, cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode != 0 and "7 values" in done.stderr
