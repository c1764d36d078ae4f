"""The trained model's last check before it is stored."""

from __future__ import annotations

from pathlib import Path

import torch


class ModelInvalid(ValueError):
    """A trained model that must not be stored, with the reason."""


def validate_model(path: Path, *, success_rate: float | None, min_success_rate: float):
    """Load a trained model file and check it: the file (models.load_model: format, shapes,
    finite values, velocity probe), every tensor of its state finite, and the success rate the
    worker measured on this file at least ``min_success_rate``. Returns the model."""
    import models

    try:
        model = models.load_model(path)
    except (ValueError, OSError) as exc:
        raise ModelInvalid(f"the trained model file does not load: {exc}") from None
    for name, tensor in list(model.state_dict().items()):
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise ModelInvalid(f"the trained model has non-finite values in {name}")
    if success_rate is None:
        raise ModelInvalid("the worker reported no success rate")
    if not success_rate >= min_success_rate:
        raise ModelInvalid(f"success rate {success_rate:.3f} on "
                           f"{model.metadata.get('success_starts')} sampled starts is below the "
                           f"threshold {min_success_rate:g}")
    return model
