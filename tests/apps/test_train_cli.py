"""`rsds train` as a user runs it: a subprocess against a real trainer on a private Zenoh port,
its exit status (0 trained, 2 refused) and what it prints."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import models
from clients import SkillClient
from services.trainer.demofile import save_demos
from tests.conftest import REPO

STARTUP_TIMEOUT = 90.0  # s: the trainer imports torch on a shared 2-core machine
# Settings for a job that is quick to train and to validate (not a good model: a finished job).
QUICK = ["--epochs", "5", "--samples-per-demo", "8", "--set", "n_starts=4",
         "--set", "min_success_rate=0.5"]


def rsds_train(env, *args, timeout=180):
    return subprocess.run([sys.executable, "-m", "apps.cli", "train", *args], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def trainer(processes, tmp_path):
    processes.env = dict(processes.env, RSDS_JOBS=str(tmp_path / "jobs"))
    processes.start("serve", "trainer", name="trainer")
    with SkillClient(timeout=5.0) as client:
        client.wait_for("trainer", timeout=STARTUP_TIMEOUT)
        yield processes.env, client


@pytest.fixture
def demo_file(tmp_path):
    from skills.lasa import load_shape

    skill = load_shape("Angle", subsample=100)
    demos = [(x.numpy(), v.numpy()) for x, v in skill.demos]
    return save_demos(tmp_path / "angle.npz", skill.manifold.spec(), demos)


@pytest.mark.slow
def test_train_from_a_demo_file_succeeds_and_prints_the_new_version(trainer, demo_file):
    env, client = trainer
    done = rsds_train(env, "angle_cli", "--demos", str(demo_file), *QUICK)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["skill"] == "angle_cli" and out["model_version"] == 1
    assert f"job {out['job']}: angle_cli, 7 demonstrations" in done.stderr
    assert "epoch" in done.stderr and "succeeded: " in done.stderr  # the bar, then the end
    progress = client.job(out["job"])
    assert progress.status == "succeeded" and progress.model_version == 1


def test_a_missing_demo_file_is_refused_before_anything_is_sent(zenoh_env, tmp_path):
    missing = tmp_path / "nowhere.npz"
    done = rsds_train(zenoh_env, "angle_cli", "--demos", str(missing), timeout=60)
    assert done.returncode == 2, done.stderr[-3000:]
    assert done.stderr.startswith("rsds train: ") and str(missing) in done.stderr
    assert done.stdout == ""


def test_a_setting_out_of_range_is_refused_by_the_trainer(trainer, demo_file):
    env, _ = trainer
    done = rsds_train(env, "angle_cli", "--demos", str(demo_file), "--epochs", "0", timeout=90)
    assert done.returncode == 2, done.stderr[-3000:]
    assert "rsds train: [invalid_argument]" in done.stderr and "epochs" in done.stderr
    assert "Traceback" not in done.stderr


def test_help_names_the_model_kinds_and_settings_of_the_library(zenoh_env):
    done = rsds_train(zenoh_env, "--help", timeout=60)
    assert done.returncode == 0
    assert "model kind: " + " | ".join(models.MODEL_KINDS) in " ".join(done.stdout.split())
    for name in models.TrainSettings.fields_help():
        assert f"  {name} " in done.stdout, name
