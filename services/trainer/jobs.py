"""The job folder: the only channel between the trainer and its worker process.

    <jobs>/<job>/job.json      skill, manifold spec, settings, submission time, trainer instance
    <jobs>/<job>/demos.npz     the checked demonstrations (services/trainer/demofile.py format)
    <jobs>/<job>/status.json   the newest progress message (what a restarted trainer reports)
    <jobs>/<job>/worker.log    the worker's stderr
    <jobs>/<job>/worker.pid    the worker's process id, while it runs
    <jobs>/<job>/model.rsds    the trained model, written by the worker, whole or not at all

Nothing here is pickled: JSON and ``.npz`` loaded with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from protocol.status import JOB_TERMINAL, JobStatus
from services.trainer.demofile import load_demos, save_demos

# The wire's status words (protocol.status), as the plain strings the job files hold.
QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELED = (s.value for s in JobStatus)
TERMINAL = JOB_TERMINAL

JOB_FILE, DEMOS_FILE, STATUS_FILE, LOG_FILE, MODEL_FILE, PID_FILE = (
    "job.json", "demos.npz", "status.json", "worker.log", "model.rsds", "worker.pid")


def write_json(path: Path, obj: dict) -> None:
    """Write JSON atomically (temporary file + os.replace)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    os.replace(tmp, path)


def read_json(path: Path) -> dict:
    obj = json.loads(Path(path).read_text())
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return obj


def create_job(root: Path, job: str, *, skill: str, manifold: dict, demos, settings: dict,
               trainer: str) -> Path:
    folder = Path(root) / job
    folder.mkdir(parents=True, exist_ok=False)
    save_demos(folder / DEMOS_FILE, manifold, demos)
    write_json(folder / JOB_FILE, {"job": job, "skill": skill, "manifold": manifold,
                                   "settings": settings, "submitted": time.time(),
                                   "trainer": trainer})
    return folder


def read_job(folder: Path) -> tuple[dict, list]:
    """(job.json, demonstrations) of a job folder."""
    spec = read_json(Path(folder) / JOB_FILE)
    _, demos = load_demos(Path(folder) / DEMOS_FILE)
    return spec, demos


def read_status(folder: Path) -> dict | None:
    try:
        return read_json(Path(folder) / STATUS_FILE)
    except (OSError, ValueError):
        return None


def unfinished(root: Path) -> list[Path]:
    """Job folders whose last recorded status is not terminal (their trainer died)."""
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for folder in sorted(root.iterdir()):
        if (folder / JOB_FILE).is_file():
            status = read_status(folder)
            if status is None or status.get("status") not in TERMINAL:
                out.append(folder)
    return out


def prune(root: Path, keep: int) -> None:
    """Delete the oldest finished job folders beyond ``keep``."""
    root = Path(root)
    if not root.is_dir():
        return
    finished = [f for f in root.iterdir() if (f / JOB_FILE).is_file()
                and (read_status(f) or {}).get("status") in TERMINAL]
    finished.sort(key=lambda f: f.stat().st_mtime)
    for folder in finished[:max(0, len(finished) - keep)]:
        shutil.rmtree(folder, ignore_errors=True)
