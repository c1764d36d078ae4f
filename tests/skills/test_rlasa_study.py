"""The R-LASA study end to end on a tiny budget, as a user runs it (``rsds eval rlasa
--manifold {uq,spd}`` in a subprocess): every method (the geodesic field included) has its
row, the report, the pictures and the models; RSDS on SPD stays symmetric and on the
manifold; bad options are refused with the reason."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from models import load_model
from skills.benchmarks import SPD_START_FACTOR, benchmark
from skills.evaluate import STUDY_METHODS, geodesic_reference
from skills.figures import METHOD_LABELS
from skills.report import read_rows
from skills.rlasa import available_shapes, load_rlasa

REPO = Path(__file__).resolve().parents[2]
# 11 samples per demonstration, 2 epochs, 20 starts: seconds of work per method.  RSDS on
# SPD is left to tests/models/test_spd.py, tests/models/test_fast_spd.py and the served
# skill's test: its rollouts are compiled now, but training stays on the torch path, where a
# velocity call costs ~80 ms whatever the batch (a study's training would take minutes).
TINY = ["--shapes", "GShape", "--seeds", "1", "--epochs", "2", "--subsample", "100",
        "--n-starts", "20"]
METHODS = {"uq": list(STUDY_METHODS), "spd": [m for m in STUDY_METHODS if m != "rsds"]}


def rsds_eval(*argv: str, timeout: float = 400) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apps.cli", "eval", *argv], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
@pytest.mark.timeout(450)
@pytest.mark.parametrize("manifold", ["uq", "spd"])
def test_eval_rlasa_command_end_to_end(tmp_path, manifold):
    out = tmp_path / "eval"
    argv = [*TINY, "--methods", *METHODS[manifold], "--set", "speed_weight=0.5"]
    done = rsds_eval("rlasa", "--manifold", manifold, *argv, "--out", str(out))
    assert done.returncode == 0, done.stderr
    rows = read_rows(out / "results.csv")
    assert [(r["shape"], r["method"]) for r in rows] == [("GShape", m)
                                                          for m in METHODS[manifold]]
    for r in rows:
        assert r["error"] == "" and 0.0 <= float(r["success_rate"]) <= 100.0
        assert float(r["dtwd"]) > 0 and float(r["velocity_mse"]) >= 0
    by = {r["method"]: r for r in rows}
    # on-manifold methods stay on it (Exp steps); the geodesic field learns nothing, converges
    for m in ("rsds", "projected_euclidean_flow", "geodesic"):
        assert m not in by or float(by[m]["off_manifold"]) < 1e-9, by[m]
    assert float(by["geodesic"]["success_rate"]) == 100.0
    assert float(by["geodesic"]["train_time_s"]) == 0.0
    if "rsds" in by:  # stable by construction, trained 2 epochs or not
        assert float(by["rsds"]["success_rate"]) == 100.0
    table = (out / "results.md").read_text()
    assert ("R-LASA on SPD(2)" if manifold == "spd" else "R-LASA on S³") in table
    for m in METHODS[manifold]:
        line = f"| GShape | {METHOD_LABELS[m]} | 1 |"
        assert line in table and line in done.stdout
    assert f"Command: `rsds eval rlasa --manifold {manifold} {' '.join(argv)} --out {out}`" \
        in table
    kind = "rsds" if "rsds" in by else "euclidean_flow"
    for name in ("fig_paths_GShape.png", "fig_stability_GShape.png", "fig_metrics.png",
                 f"models/GShape_{kind}_s0.rsds"):
        assert (out / name).stat().st_size > 0, name
    model = load_model(out / f"models/GShape_{kind}_s0.rsds")
    assert model.metadata["speed_weight"] == 0.5  # --set reaches the training
    skill = load_rlasa("GShape", manifold, subsample=100, unit_goal=True)
    with torch.no_grad():
        v = model.velocity(skill.test_demo[0])
    if kind == "rsds":
        assert model.manifold.check_tangent(skill.test_demo[0], v, atol=1e-12) is None
    if manifold == "spd":  # the study runs at the goal I (100 I rescaled, an isometry)
        assert torch.equal(model.attractor, torch.tensor([1.0, 0.0, 0.0, 1.0],
                                                         dtype=torch.float64))
        with torch.no_grad():  # the projected view's velocities: symmetric, tangent
            v = geodesic_reference(skill).velocity(skill.test_demo[0])
        mats = v.reshape(-1, 2, 2)
        assert torch.equal(mats, mats.transpose(-1, -2))
    # --shapes all: the 30 shapes of the data (recorded by --summarize, which trains nothing)
    shutil.copytree(out, tmp_path / "again")
    again = rsds_eval("rlasa", "--manifold", manifold, "--shapes", "all", "--summarize",
                      "--out", str(tmp_path / "again"))
    assert again.returncode == 0, again.stderr
    md = (tmp_path / "again" / "results.md").read_text()
    settings = json.loads(md.split("Settings of this command: `")[1].split("`")[0])
    assert settings["shapes"] == list(available_shapes(manifold)) and len(settings["shapes"]) == 30


def test_success_starts_and_the_geodesic_reference():
    """SPD's starts are a geodesic ball of 1.5 x the data's largest distance (docs/metrics.md);
    the geodesic field gets the speed and goal radius training would give RSDS."""
    bench = benchmark("rlasa-spd")
    skill = bench.load("GShape", subsample=10, radius=1.0)
    assert bench.start_radius(skill) == pytest.approx(SPD_START_FACTOR * 0.38328, rel=1e-4)
    assert benchmark("rlasa-uq").start_radius(skill) == 1.0  # ignored by spheres: uniform
    model = geodesic_reference(skill)
    speeds = torch.cat([v for _, v in skill.train_demos]).norm(dim=-1)
    assert model.hyper["speed"] == pytest.approx(float(speeds[speeds > 0].median()))
    assert model.eta is None and torch.equal(model.attractor, skill.goal)
    with pytest.raises(ValueError, match="valid benchmarks: lasa, rlasa-uq, rlasa-spd"):
        benchmark("rlasa")


@pytest.mark.parametrize("argv, message", [
    (["rlasa", "--shapes", "GShape", "--out", "x"], "--manifold"),
    (["rlasa", "--manifold", "se3", "--out", "x"], "invalid choice"),
    (["rlasa", "--manifold", "spd", "--shapes", "GSHape", "--out", "x"],
     "unknown shape(s) GSHape; valid shapes: "),
    (["rlasa", "--manifold", "uq", "--radius", "1", "--out", "x"], "unrecognized arguments"),
    (["rlasa", "--manifold", "uq", "--set", "speed_weight=-1", "--out", "x"],
     "setting speed_weight must be a number in [0, 1000], got -1"),
    (["rlasa", "--manifold", "uq", "--set", "nosuch=1", "--out", "x"],
     "unknown training settings ['nosuch']"),
    (["rlasa", "--manifold", "uq", "--set", "epochs=5", "--out", "x"],
     "--set epochs: set by the study or by its own option"),
    (["rlasa", "--manifold", "uq", "--set", "speed_weight", "--out", "x"],
     "expected KEY=VALUE, got 'speed_weight'"),
])
def test_bad_rlasa_arguments_give_a_clear_error(argv, message):
    done = rsds_eval(*argv, timeout=60)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr, done.stderr
    assert not (REPO / "x").exists()
