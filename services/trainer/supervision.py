"""The worker process of a job: started, read, stopped.

``python -m services.trainer.worker FOLDER`` is started by fork+exec of a fresh interpreter (no
Python runs in between, so the trainer's open Zenoh session is never used by a forked child).
Its stdout carries one JSON event a line (services/trainer/events.py), its stderr goes to the
job folder's log.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path

from services.trainer import jobs as J

KILL_GRACE = 2.0  # s between SIGTERM and SIGKILL of a canceled worker
_REPO = Path(__file__).resolve().parents[2]


def start_worker(folder: Path) -> subprocess.Popen:
    """Start the worker of the job in ``folder`` and note its pid there. The worker's
    PR_SET_PDEATHSIG follows the calling thread, which must live until the worker has ended."""
    env = dict(os.environ, RSDS_TRAINER_PID=str(os.getpid()))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO), env.get("PYTHONPATH")) if p)
    with open(folder / J.LOG_FILE, "wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.trainer.worker", str(folder.resolve())],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, env=env)
    (folder / J.PID_FILE).write_text(str(proc.pid))
    return proc


def end_worker(proc: subprocess.Popen, folder: Path) -> int:
    """Wait for a worker whose stdout is read to the end; return its exit status."""
    proc.stdout.close()
    rc = proc.wait()
    (folder / J.PID_FILE).unlink(missing_ok=True)
    return rc


def stop_process(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL after a grace period (in the background)."""
    if proc.poll() is not None:
        return
    proc.terminate()

    def reap():
        try:
            proc.wait(KILL_GRACE)
        except subprocess.TimeoutExpired:
            proc.kill()

    threading.Thread(target=reap, daemon=True).start()


def log_tail(folder: Path, lines: int = 3) -> str:
    """The last lines of a worker's log, for the sentence of a failed job."""
    try:
        tail = (folder / J.LOG_FILE).read_text(errors="replace").strip().splitlines()[-lines:]
    except OSError:
        return ""
    return (": " + " | ".join(tail))[:500] if tail else ""
