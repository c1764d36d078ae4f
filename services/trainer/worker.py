"""The training worker: ``python -m services.trainer.worker JOB_FOLDER``.

Reads the job folder (services/trainer/jobs.py), trains, writes ``model.rsds`` into the folder
atomically, measures the success rate of the model read back from that file (so it is the
stored model's), and reports on stdout, one JSON object a line:

    {"event": "started"}
    {"event": "progress", "epoch": 12, "epochs": 200, "loss": 0.031, "elapsed": 1.9}
    {"event": "trained", "model": "model.rsds", "elapsed": 30.2}
    {"event": "validating", "n_starts": 1000}
    {"event": "validated", "success_rate": 0.998, "elapsed": 95.0}
    {"event": "error", "message": "..."}

It lives only as long as its trainer: the kernel kills it when the trainer dies (Linux
PR_SET_PDEATHSIG), a watcher thread exits when the parent pid changes, and a broken stdout pipe
ends it on the next report. Exit status: 0 trained, 1 training failed, 3 orphaned.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

ORPHANED = 3
REPORT_PERIOD = 0.1  # s: progress lines at most at 10 Hz


def _die_with_parent(parent: int) -> None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(ORPHANED)

    def watch():
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(ORPHANED)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def emit(event: dict) -> None:
    try:
        sys.stdout.write(json.dumps(event) + "\n")
        sys.stdout.flush()
    except (BrokenPipeError, OSError):  # the trainer is gone: nobody wants this model
        os._exit(ORPHANED)


def run(folder: Path) -> int:
    from services.trainer.jobs import MODEL_FILE, read_job
    from services.trainer.validation import train_settings

    spec, demos = read_job(folder)
    settings = spec["settings"]

    import models
    from models.manifolds import manifold_from_spec

    manifold = manifold_from_spec(spec["manifold"])
    training = train_settings(settings)
    validation = None
    if settings.get("holdout") and len(demos) > 1:
        demos, validation = demos[:-1], demos[-1:]
    epochs = training.epochs * training.candidates  # the callback counts on through them
    emit({"event": "started", "epochs": epochs})
    t0 = time.monotonic()
    last = [0.0]

    def callback(epoch, loss):
        now = time.monotonic()
        if now - last[0] >= REPORT_PERIOD or epoch + 1 >= epochs:
            last[0] = now
            emit({"event": "progress", "epoch": int(epoch) + 1, "epochs": epochs,
                  "loss": float(loss), "elapsed": now - t0})
        return None

    model = models.train(demos, manifold, training, progress=False, callback=callback,
                         validation=validation)
    meta = model.metadata
    meta.update({"skill": spec["skill"], "job": spec["job"], "settings": settings})
    _write(folder / MODEL_FILE, model)
    emit({"event": "trained", "model": MODEL_FILE, "elapsed": time.monotonic() - t0})

    n_starts, seed = int(settings["n_starts"]), int(settings["seed"])
    emit({"event": "validating", "n_starts": n_starts})
    stored = models.load_model(folder / MODEL_FILE)
    rate = float(models.success_rate(stored, n_starts=n_starts, seed=seed))
    stored.metadata.update({"success_rate": rate, "success_starts": n_starts, "success_seed": seed})
    _write(folder / MODEL_FILE, stored)
    emit({"event": "validated", "success_rate": rate, "elapsed": time.monotonic() - t0})
    return 0


def _write(path: Path, model) -> None:
    import models

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(models.model_to_bytes(model))
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m services.trainer.worker JOB_FOLDER", file=sys.stderr)
        return 2
    _die_with_parent(int(os.environ.get("RSDS_TRAINER_PID", os.getppid())))
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # writing to a dead trainer ends us at once
    try:
        return run(Path(argv[0]))
    except Exception as exc:  # the trainer reports the sentence; the traceback goes to worker.log
        traceback.print_exc()
        emit({"event": "error", "message": f"{type(exc).__name__}: {exc}"})
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
