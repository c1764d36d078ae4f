"""A short training run lowers the loss and keeps 100% success: stability does not depend on
training.  Also the evaluation command end to end, on a tiny budget."""

import csv

import pytest
import torch

from skills import metrics
from skills.evaluate import main, parse_args
from skills.lasa import load_shape

N_STARTS = 100  # uniform starts; the study uses 1000 (same seed, same schedule), this keeps
# the test short on a shared 2-core machine


@pytest.fixture(scope="module")
def short_rsds():
    from models.training import train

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


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_eval_lasa_end_to_end(tmp_path):
    out = tmp_path / "eval"
    # EuclideanFlow trains and rolls out ~4x faster than RSDS; RSDS is covered above.
    code = main(["lasa", "--shapes", "GShape", "--seeds", "1", "--epochs", "3",
                 "--subsample", "50", "--n-starts", "40", "--methods", "euclidean_flow",
                 "projected_euclidean_flow", "--out", str(out)])
    assert code == 0
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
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


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_killing_the_study_kills_its_workers(tmp_path):
    """SIGTERM to `rsds eval lasa --jobs 2` (not to its group) must not leave workers training."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "eval", "lasa", "--shapes", "GShape", "WShape",
                             "--seeds", "1", "--epochs", "2000", "--jobs", "2", "--out", str(tmp_path / "eval")],
                            cwd=repo, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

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
                     and "Z" not in Path(f"/proc/{p}/stat").read_text().split(")")[-1].split()[0]]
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
def test_bad_arguments_give_a_clear_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_args(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err, err
    if "valid shapes" in message:
        assert "GShape" in err and "Sshape" in err


def test_defaults_follow_the_paper():
    args = parse_args(["lasa", "--out", "x"])
    assert args.shapes == ["PShape", "GShape", "WShape", "Multi_Models_1", "Sharpc", "Spoon",
                           "Sshape"]
    assert (args.epochs, args.lr, args.lr_decay_epoch, args.seeds) == (2000, 1e-3, 1000, 3)
    assert args.n_starts == 1000
