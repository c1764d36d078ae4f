"""Skill data: LASA handwriting on the sphere S^2 and the metrics of the paper's study.

    from skills import load_shape, PAPER_SHAPES      # skills/lasa.py
    from skills import dtwd, velocity_mse            # skills/metrics.py
    rsds eval lasa ...                               # skills/evaluate.py

Names are imported on first use, so ``import skills`` stays light (no torch until needed).
"""

_EXPORTS = {
    "load_shape": "skills.lasa", "LasaSkill": "skills.lasa", "PAPER_SHAPES": "skills.lasa",
    "available_shapes": "skills.lasa",
    "dtwd": "skills.metrics", "velocity_mse": "skills.metrics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'skills' has no attribute {name!r}")
