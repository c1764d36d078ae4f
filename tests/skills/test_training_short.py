"""A short training run lowers the loss and keeps 100% success: stability does not depend on
training.  Also the LASA study end to end on a tiny budget: the library call
(``skills.study.run``) and its command line (``rsds eval lasa``, run as a user runs it)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from models import MODEL_KINDS, TrainSettings
from skills import metrics
from skills.evaluate import STUDY_METHODS
from skills.figures import METHOD_LABELS
from skills.lasa import PAPER_SHAPES, load_shape
from skills.report import read_rows
from skills.study import Study, run

REPO = Path(__file__).resolve().parents[2]

N_STARTS = 100  # uniform starts; the study uses 1000 (same seed, same schedule), this keeps
# the test short on a shared 2-core machine


@pytest.fixture(scope="module")
def short_rsds():
    from models import train

    skill = load_shape("GShape", subsample=25)
    model = train(skill.train_demos, skill.manifold, method="rsds", epochs=8, lr=1e-2,
                  lr_decay_epoch=100, seed=0, progress=False, samples_per_demo=None)
    return skill, model


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_short_training_lowers_loss_and_keeps_full_success(short_rsds):
    skill, model = short_rsds
    history = model.metadata["loss_history"]
    assert len(history) == 8
    assert history[-1] < history[0], f"loss did not go down: {history}"
    stab = metrics.stability(model, n_starts=N_STARTS, seed=0, keep_paths=True)
    assert stab["success_rate"] == 1.0, f"{(~stab['success']).sum()} of {N_STARTS} starts failed"
    # the rollouts kept for the pictures judge success exactly as models.success_rate does
    assert metrics.stability(model, n_starts=N_STARTS, seed=0)["success_rate"] == 1.0
    torch.testing.assert_close(torch.as_tensor(stab["paths"][-1]).norm(dim=-1),
                               torch.ones(N_STARTS, dtype=torch.float64))


# the same tiny study, as options and as a library call (EuclideanFlow trains and rolls out
# ~4x faster than RSDS; RSDS is covered above)
TINY = ["--shapes", "GShape", "--seeds", "1", "--epochs", "3", "--subsample", "50",
        "--n-starts", "40", "--methods", "euclidean_flow", "projected_euclidean_flow"]
METRICS = ("success_rate", "dtwd", "dtwd_train", "velocity_mse", "velocity_mse_train",
           "off_manifold", "final_loss")


def tiny_study(out: Path) -> Study:
    return Study(out=out, shapes=("GShape",), seeds=1, subsample=50, n_starts=40,
                     methods=("euclidean_flow", "projected_euclidean_flow"),
                     training=TrainSettings(epochs=3, lr_decay_epoch=1, samples_per_demo=None))


def rsds_eval(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apps.cli", "eval", *argv], cwd=REPO,
                          capture_output=True, text=True, timeout=150)


def check_study_outputs(out: Path) -> list[dict]:
    """What a tiny study must leave in its folder; returns the rows of results.csv."""
    rows = read_rows(out / "results.csv")
    assert [(r["shape"], r["method"], r["seed"]) for r in rows] == [
        ("GShape", "euclidean_flow", "0"), ("GShape", "projected_euclidean_flow", "0")]
    for r in rows:
        assert float(r["dtwd"]) >= 0 and float(r["velocity_mse"]) >= 0
        assert float(r["train_time_s"]) > 0 and r["error"] == ""
    assert rows[1]["shared_model"] == "True"  # projected view of the EuclideanFlow model
    assert rows[0]["train_time_s"] == rows[1]["train_time_s"]
    table = (out / "results.md").read_text()
    assert "| GShape | Projected EuclideanFlow | 1 |" in table
    for name in ("fig_field_GShape.png", "fig_stability_GShape.png", "fig_metrics.png",
                 "models/GShape_euclidean_flow_s0.rsds"):
        assert (out / name).stat().st_size > 0, name
    return rows


@pytest.fixture(scope="module")
def library_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "eval"
    return out, run(tiny_study(out))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_study_library_call_end_to_end(library_study):
    out, rows = library_study
    assert check_study_outputs(out) == rows
    assert "Command: `skills.study.run`" in (out / "results.md").read_text()


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_eval_lasa_command_end_to_end(tmp_path, library_study):
    out = tmp_path / "eval"
    done = rsds_eval("lasa", *TINY, "--out", str(out))
    assert done.returncode == 0, done.stderr
    rows = check_study_outputs(out)
    assert "| GShape | Projected EuclideanFlow | 1 |" in done.stdout  # the table, printed
    md = (out / "results.md").read_text()
    assert f"Command: `rsds eval lasa {' '.join(TINY)} --out {out}`" in md
    # the command line is a front end only: the library call gave the same numbers
    for r, lib in zip(rows, library_study[1], strict=True):
        assert {k: r[k] for k in METRICS} == {k: lib[k] for k in METRICS}


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_eval_lasa_summarize_records_the_defaults(tmp_path, library_study):
    """--summarize rewrites the report from results.csv alone; results.md records the
    command's settings, which are the paper's by default."""
    shutil.copy(library_study[0] / "results.csv", tmp_path / "results.csv")
    done = rsds_eval("lasa", "--summarize", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    assert "| GShape | Projected EuclideanFlow | 1 |" in done.stdout
    md = (tmp_path / "results.md").read_text()
    settings = json.loads(md.split("Settings of this command: `")[1].split("`")[0])
    assert settings["shapes"] == list(PAPER_SHAPES)
    assert (settings["epochs"], settings["lr"], settings["lr_decay_epoch"],
            settings["seeds"], settings["n_starts"]) == (2000, 1e-3, 1000, 3, 1000)
    assert (tmp_path / "fig_metrics.png").stat().st_size > 0
    empty = rsds_eval("lasa", "--summarize", "--out", str(tmp_path / "empty"))
    assert empty.returncode == 1 and "no rows in" in empty.stderr


def _state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_killing_the_study_kills_its_workers(tmp_path):
    """SIGTERM to `rsds eval lasa --jobs 2` (not to its group) must not leave workers training."""
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "eval", "lasa", "--shapes",
                             "GShape", "WShape", "--seeds", "1", "--epochs", "2000", "--jobs", "2",
                             "--out", str(tmp_path / "eval")],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def workers() -> list[int]:
        out = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True)
        return [int(p) for p in out.stdout.split()]

    children: list[int] = []
    try:
        deadline = time.monotonic() + 90
        while len(workers()) < 2:  # the pool's workers (and its resource tracker) are up
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
        time.sleep(3.0)  # they import torch and start training
        children = workers()
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        deadline = time.monotonic() + 20
        alive = children
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [p for p in alive if Path(f"/proc/{p}").exists()
                     and "Z" not in _state(p)]
        assert alive == [], f"workers still running after the study died: {alive}"
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in set(children) | set(workers() if proc.poll() is None else []):
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.mark.parametrize("argv, message", [
    (["lasa", "--shapes", "GSHape", "--out", "x"], "unknown shape(s) GSHape; valid shapes: "),
    (["lasa", "--seeds", "0", "--out", "x"], "expected a positive integer"),
    (["lasa", "--epochs", "ten", "--out", "x"], "expected a positive integer"),
    (["lasa", "--radius", "4", "--out", "x"], "radius must be in (0, pi)"),
    (["lasa", "--methods", "gmm", "--out", "x"], "invalid choice"),
    (["lasa"], "--out"),
    (["kitti", "--out", "x"], "invalid choice"),
])
def test_bad_arguments_give_a_clear_error(argv, message):
    done = rsds_eval(*argv)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr, done.stderr
    if "valid shapes" in message:
        assert "GShape" in done.stderr and "Sshape" in done.stderr
    assert not (REPO / "x").exists()


@pytest.mark.parametrize("kwargs, message", [
    ({"shapes": ("GSHape",)}, "unknown shape(s) GSHape; valid shapes: "),
    ({"seeds": 0}, "seeds: expected a positive integer"),
    ({"radius": 4.0}, "radius must be in (0, pi)"),
    ({"methods": ("gmm",)}, "unknown method(s) gmm"),
    ({"figures": "some"}, "figures: expected one of"),
    ({"first_seed": -1}, "setting seed must be"),
    ({"training": TrainSettings()}, "samples_per_demo must be None"),
])
def test_a_bad_study_says_why(kwargs, message, tmp_path):
    with pytest.raises(ValueError) as exc:
        Study(out=tmp_path, **kwargs)
    assert message in str(exc.value)
    if "valid shapes" in message:
        assert "GShape" in str(exc.value) and "Sshape" in str(exc.value)


def test_defaults_follow_the_paper(tmp_path):
    study = Study(out=tmp_path)
    assert study.shapes == ("PShape", "GShape", "WShape", "Multi_Models_1", "Sharpc", "Spoon",
                            "Sshape")
    t = study.training
    assert (t.epochs, t.lr, t.lr_decay_epoch, study.seeds) == (2000, 1e-3, 1000, 3)
    assert study.n_starts == 1000 and study.methods == STUDY_METHODS
    # the study's work crosses into worker processes as plain data, and comes back equal
    assert Study.from_dict(json.loads(json.dumps(study.to_dict()))) == study


def test_every_method_has_a_label():
    assert set(METHOD_LABELS) == set(STUDY_METHODS) == {*MODEL_KINDS, "geodesic"}
