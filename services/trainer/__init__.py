"""The trainer: trains RSDS models from demonstrations over Zenoh, validates, stores, publishes.

    rsds serve trainer            the service (services/trainer/service.py)
    rsds train NAME --demos FILE  a job from the command line (apps/train.py)

The pieces: ``validation`` (what a submission must satisfy), ``jobs`` (the job folder that is
the only channel to the worker), ``worker`` (the training subprocess), ``store`` (the model
store with atomic versioned writes), ``demofile`` (the documented demonstration file format).
See docs/trainer.md. This package's ``__init__`` imports nothing heavy: ``demofile`` is usable
with numpy alone.
"""

from services.trainer.demofile import DemoFileError, load_demos, save_demos

__all__ = ["DemoFileError", "load_demos", "save_demos"]
