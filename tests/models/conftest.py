"""Shared fixtures: one thread (small models; the machine is shared) and one trained model."""

import os
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))

from lasa_helper import lasa_on_sphere  # noqa: E402

torch.set_num_threads(1)

# A short run on subsampled data: stability must not depend on training quality.
TRAIN_SHAPE = "GShape"
TRAIN_EPOCHS = 300
TRAIN_SAMPLES_PER_DEMO = 20


@pytest.fixture(scope="session")
def gshape_demos():
    return lasa_on_sphere(TRAIN_SHAPE)


@pytest.fixture(scope="session")
def trained_gshape(gshape_demos, tmp_path_factory):
    """RSDS trained on 6 of GShape's 7 demos on S^2 (the 7th held out).

    Under pytest-xdist the workers share one training (about 45 s): the first trains and
    writes the model file into the run's common folder, the others wait for it and read it."""
    from filelock import FileLock

    from models import load_model, save_model, train
    from models.manifolds import Sphere

    def trained():
        return train(gshape_demos[:6], Sphere(2), epochs=TRAIN_EPOCHS, lr_decay_epoch=200,
                     samples_per_demo=TRAIN_SAMPLES_PER_DEMO, validation=gshape_demos[6:],
                     progress=False, seed=0)

    if "PYTEST_XDIST_WORKER" not in os.environ:
        return trained()
    shared = tmp_path_factory.getbasetemp().parent / "trained_gshape.rsds"  # this run's own
    with FileLock(f"{shared}.lock"):
        if not shared.exists():
            save_model(trained(), shared)
    return load_model(shared)
