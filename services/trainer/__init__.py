"""The trainer: trains RSDS models from demonstrations over Zenoh, validates, stores, publishes.

    rsds serve trainer            the service (services/trainer/service.py)
    rsds train NAME --demos FILE  a job from the command line (apps/train.py)

The pieces, one job each: ``validation`` (what a submission must satisfy), ``jobs`` (the job
folder that is the only channel to the worker), ``board`` (the jobs and their queue),
``supervision`` (starting and stopping the worker process), ``worker`` (the training
subprocess), ``events`` (its progress lines), ``model_check`` (the trained model's last check),
``release`` (storing and publishing), ``recovery`` (jobs a dead trainer left),
``store_query`` (the model store's queryable), ``demofile`` (the documented demonstration
file format). The model store itself is services/model_store.py, shared with the skill server.
See docs/trainer.md. This package's ``__init__`` imports nothing: ``demofile`` is usable with
numpy alone.
"""
