"""Issue 15's study outputs: the DTWD ratio to the geodesic field in results.md, and the page of
per-shape panels (skills/panels.py), from a tiny RSDS + geodesic study."""

from pathlib import Path

import numpy as np
import pytest
import torch

from models import TrainSettings
from skills.lasa import load_shape
from skills.panels import _plane
from skills.report import results_table
from skills.study import Study, run


def _row(shape, method, dtwd, seed=0):
    return dict(shape=shape, method=method, seed=seed, success_rate=100.0, dtwd=dtwd,
                dtwd_train=dtwd, velocity_mse=0.01, train_time_s=1.0, off_manifold=0.0,
                shared_model="False")


def test_the_table_gives_each_methods_ratio_to_the_geodesic_field():
    rows = [_row("A", "rsds", 0.02), _row("A", "rsds", 0.04, seed=1),
            _row("A", "geodesic", 0.30), _row("B", "rsds", 0.10), _row("B", "geodesic", 0.20)]
    table = results_table(rows)
    assert "| DTWD / geodesic field's |" in table
    assert "| A | RSDS | 2 | 100.00 (100.0) | 0.0300 ± 0.0141 | 0.100 |" in table
    assert "| B | RSDS | 1 | 100.00 (100.0) | 0.1000 ± 0.0000 | 0.500 |" in table
    assert "| A | Geodesic field (no learning) | 1 | 100.00 (100.0) | 0.3000 ± 0.0000 | 1.000 |" \
        in table
    # summary: the worst shape, and how many shapes reach one fifth of the geodesic's
    assert "| RSDS | 3 | 100.00 | 3/3 | 0.0533 | 0.500 (B) | 1/2 |" in table
    no_reference = results_table([_row("A", "rsds", 0.02)])
    assert "| A | RSDS | 1 | 100.00 (100.0) | 0.0200 ± 0.0000 | – |" in no_reference


def test_panel_coordinates_are_the_letter_as_written():
    """On LASA's S^2 the panel plane is Log at the north pole, x and y: the planar letter
    scaled by the shape's rad/mm, exactly (Exp at the goal is an isometry along rays)."""
    from skills.lasa import planar_demos

    skill = load_shape("GShape", subsample=20)
    plane = _plane(skill)
    raw, _ = planar_demos("GShape")[0]
    idx = np.r_[0:1000:20, 999]
    got = plane(skill.train_demos[0][0].numpy())
    np.testing.assert_allclose(got, skill.scale * raw[idx], atol=1e-12)


@pytest.mark.slow
@pytest.mark.timeout(600)  # 30 s idle; 227 s at load 22
def test_a_study_of_rsds_and_the_geodesic_field_draws_the_panels(tmp_path: Path):
    torch.set_num_threads(1)
    out = tmp_path / "eval"
    study = Study(out=out, shapes=("Line", "GShape"), seeds=1, subsample=50, n_starts=20,
                  methods=("rsds", "geodesic"), figures="none",
                  training=TrainSettings(epochs=2, lr_decay_epoch=1, samples_per_demo=None,
                                         rollout_horizon=2))
    rows = run(study)
    assert {(r["shape"], r["method"]) for r in rows} == {
        (s, m) for s in ("Line", "GShape") for m in ("rsds", "geodesic")}
    md = (out / "results.md").read_text()
    assert "DTWD / geodesic field's" in md and "| Line | Geodesic field (no learning) | 1 |" in md
    panels = out / "fig_panels.png"
    assert panels.stat().st_size > 10_000
    import matplotlib.image

    height, width = matplotlib.image.imread(panels).shape[:2]
    assert width > height  # one row of six panels, two of them drawn
