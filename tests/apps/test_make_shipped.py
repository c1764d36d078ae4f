"""``python -m apps.make_shipped --from-recordings``: retrains a shipped skill on its committed
recordings (nothing taught again, nothing written beside the model) with its task's far-field
weight, as a user runs it."""

import subprocess
import sys
from pathlib import Path

import pytest

import models
from models.demos import data_hash, validate_demos
from models.manifolds import pose_manifold
from services.trainer.demofile import load_demos
from skills.preprocess import preprocess
from skills.teacher import TASKS

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_retrain_from_the_committed_recordings(tmp_path):
    done = subprocess.run([sys.executable, "-m", "apps.make_shipped", "--epochs", "2",
                           "--tasks", "draw", "--from-recordings", "--out", str(tmp_path)],
                          cwd=REPO, capture_output=True, text=True, timeout=280)
    assert done.returncode == 0, done.stderr
    assert "10 recorded demonstrations read from" in done.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["draw.rsds"]  # no recordings written
    model = models.load_model(tmp_path / "draw.rsds")
    shipped = models.load_model(REPO / "skills" / "shipped" / "draw.rsds")
    assert model.metadata["far_weight"] == 0.2 == shipped.metadata["far_weight"]
    assert model.metadata["epochs"] == 2 and model.metadata["skill"] == "draw"
    # the same recordings, preprocessed the same way: the same training data.  Against the
    # library's preprocessing run here, not the shipped model's digest: the preprocessed
    # floats' last bits depend on the CPU's SIMD paths (AVX-512 and AVX2 machines differ)
    _, stored = load_demos(REPO / "skills" / "shipped" / "draw_demos.npz")
    demos = preprocess([(times, poses) for poses, times in stored], pose_manifold().spec(),
                       target=TASKS["draw"].target,
                       rate_hz=shipped.metadata["preprocess"]["rate_hz"])
    assert model.metadata["data_sha256"] == data_hash(validate_demos(demos[:-1],
                                                                     pose_manifold()))
    for key in ("n_demos", "n_train_samples"):
        assert model.metadata[key] == shipped.metadata[key]
    assert model.hyper["flow_scale"] == pytest.approx(shipped.hyper["flow_scale"])
