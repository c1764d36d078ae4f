"""The worker's events (one JSON object a line on its stdout, services/trainer/worker.py),
applied to its job.

A line that is not a JSON object, or an event with unreadable fields, is skipped: the worker's
exit status and its error event are what decide a job's end.
"""

from __future__ import annotations

import json
import time

from services.trainer.board import Job, JobBoard

PUBLISH_PERIOD = 0.1  # s: progress at most ~10 Hz; status changes are published at once
MAX_LINE = 65536  # bytes: a longer line is no event of ours


def parse_event(line: bytes) -> dict | None:
    """The event of one stdout line, or None."""
    if len(line) > MAX_LINE:
        return None
    try:
        event = json.loads(line)
    except ValueError:
        return None
    return event if isinstance(event, dict) else None


def apply_event(board: JobBoard, job: Job, event: dict) -> str | None:
    """Apply one event to ``job``; return the sentence of an error event, else None."""
    kind = event.get("event")
    if kind == "progress":
        _progress(board, job, event)
    elif kind == "started":
        board.update(job, message="training")
    elif kind == "validating":
        board.update(job, message="measuring the success rate", eta_s=None)
    elif kind == "validated":
        try:
            job.success_rate = float(event["success_rate"])
        except (KeyError, TypeError, ValueError):
            pass
    elif kind == "error":
        return str(event.get("message", "unknown error"))[:500]
    return None


def _progress(board: JobBoard, job: Job, event: dict) -> None:
    try:
        epoch, elapsed = int(event["epoch"]), float(event["elapsed"])
        loss = float(event["loss"])
    except (KeyError, TypeError, ValueError):
        return
    with board.cond:
        job.epoch, job.loss = epoch, loss
        job.eta_s = elapsed / max(epoch, 1) * max(job.epochs - epoch, 0)
        if time.monotonic() - job.last_publish >= PUBLISH_PERIOD or epoch >= job.epochs:
            board.publish(job)
