"""The whole loop over real processes: teach five demonstrations in the simulator service,
train them in the trainer (a few epochs), see the skill server hot-swap to the new skill,
execute it and converge. Lock-step clock throughout, so it takes seconds of wall time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clients import Pose, SkillClient
from tests.services.trainer_helpers import STARTUP_TIMEOUT, wait_served

GOAL = np.array([0.5, 0.05, 0.25, 1.0, 0.0, 0.0, 0.0])  # hand down, above the table
TURN = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)  # 90 deg about the tool axis
QUICK = dict(epochs=15, samples_per_demo=12, n_starts=8, min_success_rate=0.5)
STARTS = [  # joint offsets from home (rad): five start poses
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.2, 0.1, 0.0, 0.1, 0.0, 0.0, 0.1],
    [-0.2, 0.0, 0.1, -0.1, 0.0, 0.1, -0.1],
    [0.1, -0.1, 0.0, 0.2, 0.1, -0.1, 0.0],
    [-0.1, 0.15, -0.1, 0.0, 0.0, 0.1, 0.2],
]
HOME = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])


@pytest.fixture
def stack(processes, zenoh_env):
    processes.start("serve", "skill-server", name="skill-server")
    processes.start("serve", "sim", "--clock", "lockstep", name="sim")
    processes.start("serve", "trainer", name="trainer")
    client = SkillClient(config=zenoh_env["RSDS_ZENOH_CONFIG"], prefix=zenoh_env["RSDS_PREFIX"],
                         timeout=10.0)
    client.wait_for("skill_server", "sim", "trainer", timeout=STARTUP_TIMEOUT)
    yield client
    client.close()


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_teach_train_hot_swap_execute(stack):
    client = stack
    demos = []
    for offsets in STARTS:
        client.reset(HOME + np.array(offsets))
        start = client.state()["pose"].as_array()
        above = np.r_[GOAL[:3] + [0.0, 0.0, 0.08], TURN]
        goal = np.r_[GOAL[:3], TURN]
        with client.teach(rate_hz=10, task="loop") as rec:
            rec.guide_along([start, above, goal], speed=0.15, settle=0.3)
            demos.append(rec.demonstration())
    assert all(len(d.times) >= 10 for d in demos)
    served = {s.name: s.model_version for s in client.skills()}
    assert "taught" not in served
    job = client.train("taught", demos, manifold="R3xS3", **QUICK)  # poses and times only
    version = job.result(timeout=120)
    assert wait_served(client, "taught", version) == version
    info = client.info("taught")
    np.testing.assert_allclose(info.attractor[:3], GOAL[:3], atol=0.01)  # where demos ended
    client.reset()
    run = client.execute("taught", Pose(tuple(info.attractor[:3]), tuple(info.attractor[3:])),
                         timeout=30.0)
    result = run.result(timeout=120)
    assert result.succeeded, result
    assert result.model_version == version  # the hot-swapped model drove it
