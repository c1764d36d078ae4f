"""Faults under the real process manager: `rsds up --detach` runs the simulator, the skill
server and the trainer under supervisord, and each test `kill -9`s one of them while an
execution and a training job are in flight. supervisord restarts the victim; nobody else is
touched.

What must hold (docs/reliability.md "Faults"): the robot never exceeds its velocity,
acceleration and jerk limits on the recorded ticks; no model file is lost or half-written;
the execution and the job each end with a status the client sees within its bound; a job the
dead trainer had accepted ends failed with that reason (never vanishes); and afterwards
everything serves again with no manual step.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import models
from clients import Pose, SkillClient
from clients.training import TrainingFailed
from protocol.config import ENV_CONFIG, ENV_PREFIX
from services.launcher import Stack, private_env
from tests.conftest import REPO, wait_until
from tests.network.drive import limits_check
from tests.services.trainer_helpers import lasa_demos

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

STARTUP_TIMEOUT = 120.0  # s: three services import torch on a shared 2-core machine
GOAL = Pose((0.5, -0.2, 0.3), Pose.HAND_DOWN)
# Small and slow enough to be mid-run at the kill; what is tested is its fate, not its model.
JOB = dict(epochs=5, samples_per_demo=8, n_starts=4, min_success_rate=0.0, hidden_layers=1,
           n_charts=2, steps_per_chart=4)
# The bounds a client sees an end within, from the kill (s). Skill server: the simulator
# aborts after 1 s of silence (abort_after_s) and publishes the result; simulator: the client
# finds no simulator (or a restarted one that does not know the goal) and ends the execution
# ABORTED; trainer: the client sees the trainer's liveliness token end. Each is a second or
# two at most; the bound leaves room for a loaded machine.
END_BOUND = 5.0  # s
AT_REST = 1e-3  # m/s, rad/s: the measured tool twist of a robot holding still
RESTART_BOUND = 90.0  # s: supervisord restarts at once; the service imports torch again


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """The default stack under supervisord on a private port; its client."""
    root = tmp_path_factory.mktemp("faults")
    env = private_env(root, prefix="rsdsfaults", log_level="DEBUG")
    saved = {k: os.environ.get(k) for k in (ENV_CONFIG, ENV_PREFIX)}
    os.environ.update({k: env[k] for k in saved})
    up = subprocess.run([sys.executable, "-m", "apps.cli", "--root", str(root), "up", "--detach"],
                        env=env, capture_output=True, text=True, timeout=STARTUP_TIMEOUT, cwd=REPO)
    stack = Stack(root)
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        with SkillClient(timeout=5.0) as client:
            client.wait_for("skill_server", "sim", "trainer", timeout=STARTUP_TIMEOUT)
            yield stack, client
    finally:
        stack.down()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def pid_of(stack: Stack, program: str) -> int:
    (info,) = [p for p in stack.processes() if p["name"] == program]
    return info["pid"]


def wait_restarted(stack: Stack, program: str, old: int) -> int:
    def restarted():
        (info,) = [p for p in stack.processes() if p["name"] == program]
        return info["pid"] not in (0, old) and info["statename"] == "RUNNING" and info["pid"]
    return wait_until(restarted, RESTART_BOUND, interval=0.2, what=f"{program} restarted")


def start_job(client: SkillClient, skill: str):
    job = client.train(skill, lasa_demos("Angle"), manifold="S2", **JOB)
    wait_until(lambda: job.progress(refresh=True).status != "queued", 60.0,
               what=f"job {job.id} running")
    return job


def check_store(root: Path) -> dict[str, list[int]]:
    """Every stored model file loads whole; versions are 1..n; no temporary file is left."""
    store = root / "var" / "models"
    out = {}
    for folder in sorted(p for p in store.iterdir() if p.is_dir()):
        files = sorted(folder.iterdir())
        versions = sorted(int(f.stem) for f in files if f.suffix == ".rsds")
        assert versions == list(range(1, len(versions) + 1)), (folder, files)
        assert [f.name for f in files if f.suffix != ".rsds"] == [], files
        for version in versions:
            models.model_from_bytes((folder / f"{version}.rsds").read_bytes())
        out[folder.name] = versions
    return out


def serves_again(client: SkillClient) -> None:
    """An execution succeeds within the limits, and the trainer answers."""
    wait_until(lambda: answers(client), RESTART_BOUND, interval=0.5, what="velocity answered")
    client.wait_for("skill_server", "sim", "trainer", timeout=RESTART_BOUND)
    client.reset()  # from home: the last execution may have ended at GOAL
    run = client.execute("geodesic", GOAL, timeout=20)
    result = run.result(timeout=60, records=True)
    assert result.succeeded, result
    assert limits_check(result.records)["over_limits"] == []


def answers(client: SkillClient) -> bool:
    try:
        return client.velocity("geodesic", [0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0]).shape == (7,)
    except Exception:
        return False


def kill_mid_run(stack: Stack, client: SkillClient, program: str, skill: str, *,
                 queue: str | None = None):
    """Start a job (and a second one for skill ``queue``, waiting behind it as
    ``job.queued``) and an execution; kill -9 ``program`` 0.5 s into the execution; return
    (job, execution, time of the kill, the victim's old pid)."""
    job = start_job(client, skill)
    if queue is not None:
        job.queued = client.train(queue, lasa_demos("Angle"), manifold="S2", **JOB)
        # one job at a time (compose.yaml): the second waits
        assert job.queued.progress(refresh=True).status == "queued"
    client.reset()  # from home, so that the execution is under way at the kill
    run = client.execute("geodesic", GOAL, timeout=20)
    time.sleep(0.5)
    old = pid_of(stack, program)
    os.kill(old, signal.SIGKILL)
    return job, run, time.monotonic(), old


def test_kill_9_of_the_skill_server(stack):
    supervised, client = stack
    job, run, killed, old = kill_mid_run(supervised, client, "skill-server", "faultss")
    result = run.result(timeout=30, records=True)
    seen = time.monotonic() - killed
    assert result.status == "aborted" and "velocity source silent" in result.reason, result
    assert seen < END_BOUND, seen
    print(f"skill server killed: execution {result.status} seen after {seen:.2f} s")
    check = limits_check(result.records)
    assert check["over_limits"] == [], check
    # The brake started 50 ms into the silence; on a starved machine the 1 s abort (wall
    # time) can come before it ends (simulated time), and the simulator's hold finishes it.
    wait_until(lambda: np.linalg.norm(client.state()["twist"]) < AT_REST, 5.0, what="at rest")
    version = job.result(timeout=180)  # the trainer is untouched: the job finishes
    wait_restarted(supervised, "skill-server", old)
    serves_again(client)
    wait_until(lambda: served_version(client, "faultss") == version, 30.0, what="new model served")
    assert check_store(supervised.root)["faultss"] == [version]


def served_version(client: SkillClient, skill: str):
    try:
        return client.velocity_with_version(skill, [0.0, 0.0, 1.0]).model_version
    except Exception:
        return None


def test_kill_9_of_the_trainer(stack):
    supervised, client = stack
    job, run, killed, old = kill_mid_run(supervised, client, "trainer", "faulttr",
                                         queue="faulttq")
    queued = job.queued
    for accepted in (job, queued):
        with pytest.raises(TrainingFailed, match="is gone"):
            accepted.result(timeout=END_BOUND)
    seen = time.monotonic() - killed
    assert seen < END_BOUND, seen
    result = run.result(timeout=60, records=True)  # the execution does not need the trainer
    assert result.succeeded, result
    assert limits_check(result.records)["over_limits"] == []
    wait_restarted(supervised, "trainer", old)
    client.wait_for("trainer", timeout=RESTART_BOUND)
    # The job did not vanish: the restarted trainer answers for it, failed with the reason.
    for accepted, was in ((job, "running"), (queued, "queued")):
        progress = wait_until(lambda a=accepted: _job(client, a.id), 30.0, what="job answered")
        assert progress.status == "failed", progress
        assert f"the trainer stopped while the job was {was}" in progress.message, progress
    stored = check_store(supervised.root)
    assert "faulttr" not in stored and "faulttq" not in stored
    print(f"trainer killed: both jobs failed at the client after {seen:.2f} s")
    serves_again(client)


def _job(client: SkillClient, job: str):
    try:
        return client.job(job)
    except Exception:
        return None


def test_kill_9_of_the_simulator(stack):
    supervised, client = stack
    job, run, killed, old = kill_mid_run(supervised, client, "sim", "faultsim")
    result = run.result(timeout=30)
    seen = time.monotonic() - killed
    assert seen < END_BOUND, seen
    print(f"simulator killed: execution {result.status} seen after {seen:.2f} s")
    assert result.status == "aborted" and "simulator" in result.reason, result
    version = job.result(timeout=180)  # the trainer is untouched: the job finishes
    wait_restarted(supervised, "sim", old)
    client.wait_for("sim", timeout=RESTART_BOUND)
    serves_again(client)
    assert served_version(client, "faultsim") == version
    assert check_store(supervised.root)["faultsim"] == [version]
    assert np.isfinite(client.state()["twist"]).all()
