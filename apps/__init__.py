"""The programs a person runs: the ``rsds`` command line and its verbs.

    apps/cli.py           rsds up | down | status | logs | serve | health | skills | query
    apps/demo.py          rsds demo: the main job on its embedded default
    apps/train.py         rsds train: submit a training job, follow it with a progress bar
    apps/make_shipped.py  python -m apps.make_shipped: retrain the shipped skills

The top layer: it imports ``clients``, ``services`` and ``skills``; nothing imports it
(docs/architecture.md).
"""
