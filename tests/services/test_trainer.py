"""The trainer and the model lifecycle as real processes: train, store, publish, hot-swap."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from clients import InvalidRequest, ServiceUnavailable, TrainingCanceled, TrainingFailed
from protocol import ErrorCode, Keys, decode, encode, encode_array, parse_error
from tests.services.trainer_helpers import (
    STARTUP_TIMEOUT,
    client_for,
    geodesic_bytes,
    lasa_demos,
    wait_served,
)

# seconds, not minutes
QUICK = dict(epochs=15, samples_per_demo=12, n_starts=8, min_success_rate=0.5)
LONG = dict(epochs=100_000, samples_per_demo=12)  # a job that runs until it is stopped
# rad/s: the served velocity is the stored model's, bit for bit up to float noise
VELOCITY_ATOL = 1e-9


def test_a_job_ends_with_a_new_version_served_and_its_velocities(processes, zenoh_env, tmp_path):
    store = tmp_path / "models" / "angle"
    store.mkdir(parents=True)  # version 1 in the store: the plain geodesic field on S^2
    (store / "1.rsds").write_bytes(geodesic_bytes("angle", 1, manifold="S2"))
    zenoh_env["RSDS_JOBS"] = str(tmp_path / "jobs")
    processes.start("serve", "skill-server", name="skill-server")
    processes.start("serve", "trainer", name="trainer")
    with client_for(zenoh_env) as client:
        client.wait_for("skill_server", "trainer", timeout=STARTUP_TIMEOUT)
        x = np.array([[np.sin(0.5), 0.0, np.cos(0.5)], [0.0, np.sin(0.7), np.cos(0.7)]])
        reply = client.velocity_with_version("angle", x)
        before, v_before = reply.xdot, reply.model_version

        # two candidates: any training setting passes through the trainer to models.train
        job = client.train("angle", lasa_demos(), manifold="S2", candidates=2, **QUICK)
        events = list(job)
        version = job.result(timeout=5.0)
        statuses = [e.status for e in events]
        assert statuses[0] == "queued" and statuses[-1] == "succeeded", statuses
        assert "running" in statuses, statuses
        epochs = [e.epoch for e in events if e.status == "running"]
        assert epochs == sorted(epochs) and max(epochs) == 2 * QUICK["epochs"]  # both counted
        assert all(np.isfinite(e.loss) for e in events if e.epoch > 0)
        assert any(e.eta_s is not None and e.eta_s >= 0 for e in events if e.status == "running")
        assert version == 2 and events[-1].model_version == 2
        assert sorted(p.name for p in store.iterdir()) == ["1.rsds", "2.rsds"]

        wait_served(client, "angle", version)
        reply = client.velocity_with_version("angle", x)
        after, v_after = reply.xdot, reply.model_version
        assert (v_before, v_after) == (1, 2)
        assert not np.allclose(after, before), "the served velocities did not change"
        import models  # the served velocities are the stored model's

        stored = models.load_model(store / "2.rsds")
        np.testing.assert_allclose(after, stored.velocity(x).detach().numpy(), atol=VELOCITY_ATOL)
        info = client.info("angle")
        assert info.model_version == 2 and info.metadata["job"] == job.id
        assert info.metadata["candidates"] == 2 and len(info.metadata["candidate_seeds"]) == 2
        assert info.metadata["success_rate"] >= QUICK["min_success_rate"]


def test_queue_full_is_busy_and_cancel_stops_queued_and_running_jobs(processes, zenoh_env,
                                                                     tmp_path):
    zenoh_env["RSDS_JOBS"] = str(tmp_path / "jobs")
    trainer = processes.start("serve", "trainer", "--queue", "1", name="trainer")
    demos = lasa_demos()
    with client_for(zenoh_env) as client:
        client.wait_for("trainer", timeout=STARTUP_TIMEOUT)
        running = client.train("a", demos, manifold="S2", **LONG)
        deadline = time.monotonic() + 60
        while running.progress(refresh=True).status != "running":
            assert time.monotonic() < deadline
            time.sleep(0.2)
        queued = client.train("b", demos, manifold="S2", **LONG)
        with pytest.raises(ServiceUnavailable, match="busy.*queue is full"):
            client.train("c", demos, manifold="S2", **LONG)
        assert queued.cancel().status == "canceled"
        with pytest.raises(TrainingCanceled, match="before it started"):
            queued.result(timeout=5)
        # a running worker is killed
        while running.progress().epoch == 0:
            assert time.monotonic() < deadline
            time.sleep(0.2)
        pid = int((tmp_path / "jobs" / running.id / "worker.pid").read_text())
        assert running.cancel().status == "canceled"
        with pytest.raises(TrainingCanceled):
            running.result(timeout=10)
        assert not _alive(pid)
        assert not (tmp_path / "models" / "a").exists()
        # a trainer stopped (SIGTERM) mid-job fails the job, and says so
        last = client.train("d", demos, manifold="S2", **LONG)
        while last.progress(refresh=True).epoch == 0:
            assert time.monotonic() < deadline + 30
            time.sleep(0.2)
        processes.stop(trainer)
        with pytest.raises(TrainingFailed, match="shut down during the job") as err:
            last.result(timeout=10)
        assert not isinstance(err.value, TrainingCanceled)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "State:\tZ" not in f.read()  # a zombie has exited
    except FileNotFoundError:
        return False


def test_a_trainer_killed_mid_job_leaves_no_model_and_the_job_fails(processes, zenoh_env, tmp_path):
    zenoh_env["RSDS_JOBS"] = str(tmp_path / "jobs")
    trainer = processes.start("serve", "trainer", name="trainer")
    with client_for(zenoh_env) as client:
        client.wait_for("trainer", timeout=STARTUP_TIMEOUT)
        job = client.train("doomed", lasa_demos(), manifold="S2", **LONG)
        deadline = time.monotonic() + 60
        while job.progress().epoch == 0:
            assert time.monotonic() < deadline, job.progress()
            time.sleep(0.2)
        pid = int((tmp_path / "jobs" / job.id / "worker.pid").read_text())
        os.kill(trainer.pid, signal.SIGKILL)  # the trainer only, not its process group
        t0 = time.monotonic()
        with pytest.raises(TrainingFailed, match="trainer .* is gone"):
            job.result(timeout=20)
        assert time.monotonic() - t0 < 10
        deadline = time.monotonic() + 5
        while _alive(pid):  # the worker notices its trainer's death and exits
            assert time.monotonic() < deadline, "the orphaned worker still runs"
            time.sleep(0.1)
        store = tmp_path / "models" / "doomed"
        assert not store.exists() or not any(store.iterdir())
        # a restarted trainer reports the job failed
        processes.start("serve", "trainer", name="trainer-2")
        client.wait_for("trainer", timeout=STARTUP_TIMEOUT)
        deadline = time.monotonic() + 20
        while True:
            try:
                p = client.job(job.id)
                break
            except ServiceUnavailable:
                assert time.monotonic() < deadline
                time.sleep(0.2)
        assert p.status == "failed" and "stopped while the job was running" in p.message


def test_the_skill_server_fetches_stored_models_from_a_trainer_that_appears_later(
        processes, zenoh_env, tmp_path):
    """Store on the trainer's side only; the skill server starts first, with an empty store."""
    trainer_store = tmp_path / "trainer-models"
    (trainer_store / "arc").mkdir(parents=True)
    (trainer_store / "arc" / "1.rsds").write_bytes(geodesic_bytes("arc", 1, manifold="S2"))
    (trainer_store / "arc" / "2.rsds").write_bytes(geodesic_bytes("arc", 2, manifold="S2",
                                                                  speed=2.0))
    (trainer_store / "arc" / "3.rsds").write_bytes(b"\x85corrupt newest version")
    zenoh_env["RSDS_JOBS"] = str(tmp_path / "jobs")
    processes.start("serve", "skill-server", name="skill-server")
    with client_for(zenoh_env) as client:
        client.wait_for("skill_server", timeout=STARTUP_TIMEOUT)
        assert "arc" not in [s.name for s in client.skills()]
        processes.start("serve", "trainer", "--store", str(trainer_store), name="trainer")
        client.wait_for("trainer", timeout=STARTUP_TIMEOUT)
        assert wait_served(client, "arc", 2) == 2  # the newest valid one
        x = np.array([np.sin(1.0), 0.0, np.cos(1.0)])
        assert np.linalg.norm(client.velocity("arc", x)) == pytest.approx(2.0, rel=1e-6)


BAD_SUBMISSIONS = [
    ("empty", lambda d: [], {}, "no demonstrations"),
    ("NaN", lambda d: [(np.where(np.arange(3) == 0, np.nan, d[0][0]), d[0][1])] + d[1:], {},
     "NaN or Inf"),
    ("wrong dimension", lambda d: [(x[:, :2], v[:, :2]) for x, v in d], {}, "wrong dimension"),
    ("off the manifold", lambda d: [(1.5 * x, v) for x, v in d], {}, "off the manifold"),
    ("a single sample", lambda d: [(x[-1:], v[-1:]) for x, v in d], {}, "single sample"),
    ("inconsistent goals",  # the last demonstration run backwards: it ends at another goal
     lambda d: d[:-1] + [(d[-1][0][::-1].copy(), -d[-1][1][::-1].copy())], {},
     "inconsistent goals"),
    ("unknown setting", lambda d: d, {"learning_rate": 0.1}, "unknown setting(s) learning_rate"),
    ("setting out of range", lambda d: d, {"epochs": -3}, "setting epochs must be an integer"),
]


@pytest.fixture(scope="module")
def trainer_only(module_stack):
    env, procs = module_stack
    env["RSDS_JOBS"] = env["RSDS_MODELS"] + "-jobs"
    procs.start("serve", "trainer", name="trainer")
    client = client_for(env)
    client.wait_for("trainer", timeout=STARTUP_TIMEOUT)
    yield client
    client.close()


@pytest.mark.parametrize("case, change, settings, words", BAD_SUBMISSIONS,
                         ids=[c[0] for c in BAD_SUBMISSIONS])
def test_bad_demonstrations_are_refused_at_submission(trainer_only, case, change, settings, words):
    demos = lasa_demos(subsample=100)
    with pytest.raises(InvalidRequest) as err:
        trainer_only.train("refused", change(demos), manifold="S2", **settings)
    assert "[invalid_argument]" in str(err.value), f"{case}: {err.value}"
    assert words in str(err.value), f"{case}: {err.value}"


def raw_query(env: dict, key: str, msg: dict, timeout: float = 10.0) -> list:
    """The replies to one query sent on a Zenoh session of its own, with no client in between
    to refuse it first: each a decoded map, or (code, sentence) for an error reply."""
    import zenoh

    from protocol.config import zenoh_config

    with zenoh.open(zenoh_config(role="client", path=env["RSDS_ZENOH_CONFIG"])) as session:
        return [decode(r.ok.payload.to_bytes()) if r.ok is not None
                else parse_error(r.err.payload.to_bytes())
                for r in session.get(key, payload=encode(msg), timeout=timeout)]


def test_bad_skill_name_and_manifold_are_refused(trainer_only, module_stack):
    env, _ = module_stack
    demos = lasa_demos(subsample=100)
    wire_demos = [{"positions": encode_array(x), "velocities": encode_array(v)} for x, v in demos]
    replies = raw_query(env, Keys(env["RSDS_PREFIX"]).train(),
                        {"skill": "no/slash", "manifold": {"type": "sphere", "dim": 2},
                         "demos": wire_demos})
    assert len(replies) == 1 and replies[0][0] == ErrorCode.INVALID_ARGUMENT.value, replies
    assert "invalid skill name" in replies[0][1]
    with pytest.raises(InvalidRequest, match="manifold"):
        trainer_only.train("ok", demos, manifold={"type": "torus", "dim": 2})
    with pytest.raises(InvalidRequest, match="wrong dimension"):  # demos on S^2 said to be R3xS3
        trainer_only.train("ok", demos, manifold="R3xS3")


def test_rsds_train_command_trains_from_a_demo_file(trainer_only, module_stack, tmp_path):
    import json
    import subprocess
    import sys

    from services.trainer.demofile import save_demos
    from tests.conftest import REPO

    env, _ = module_stack
    demos = lasa_demos(subsample=100)
    path = save_demos(tmp_path / "angle.npz", {"type": "sphere", "dim": 2}, demos)
    cmd = [sys.executable, "-m", "apps.cli", "train", "from_file", "--demos", str(path),
           "--epochs", "5",
           "--samples-per-demo", "8", "--set", "n_starts=4", "--set", "min_success_rate=0.5"]
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=150)
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["skill"] == "from_file" and out["model_version"] == 1
    assert "succeeded" in done.stderr and "epoch" in done.stderr  # the progress bar and the end
    # lasa:<shape> is accepted (not waited for); a bad setting is refused with exit status 2
    done = subprocess.run([*cmd[:4], "from_lasa", "--demos", "lasa:Angle", "--no-wait"], env=env,
                          cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    job = done.stdout.strip().splitlines()[-1]
    assert trainer_only.job(job).status in ("queued", "running")
    # do not train it for real
    canceled = raw_query(env, Keys(env["RSDS_PREFIX"]).train_cancel(job), {})
    assert canceled[0]["status"] == "canceled", canceled
    done = subprocess.run([*cmd[:7], "--set", "epochz=3"], env=env, cwd=REPO,
                          capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2 and "unknown setting(s) epochz" in done.stderr
