"""The jobs a trainer knows and the queue of those waiting.

Every change of a job's state goes through the board, under its one lock (``cond``): it is
written to the job folder (what a restarted trainer reads) and published at once.
"""

from __future__ import annotations

import collections
import logging
import shutil
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from protocol import ErrorCode, ProtocolError
from services.trainer import jobs as J
from services.trainer.supervision import KILL_GRACE, stop_process

log = logging.getLogger("rsds.trainer")

KEEP_JOBS = 100  # finished job folders kept on disk
SHUT_DOWN_DURING = "the trainer shut down during the job"


@dataclass
class Job:
    id: str
    skill: str
    folder: Path
    settings: dict
    status: str = J.QUEUED
    message: str = ""
    epoch: int = 0
    epochs: int = 0
    loss: float | None = None
    eta_s: float | None = None
    model_version: int | None = None
    success_rate: float | None = None
    proc: subprocess.Popen | None = field(default=None, repr=False)
    cancel_requested: bool = False
    last_publish: float = 0.0

    def progress(self) -> dict:
        msg = {"job": self.id, "skill": self.skill, "status": self.status, "epoch": self.epoch,
               "epochs": self.epochs, "loss": self.loss, "eta_s": self.eta_s,
               "message": self.message}
        if self.model_version is not None:
            msg["model_version"] = self.model_version
        return msg


class JobBoard:
    """Jobs by id, the queue, and whether the trainer is stopping."""

    def __init__(self, jobs_root: Path, publish: Callable[[Job], None], *, queue_size: int):
        self.jobs_root = Path(jobs_root)
        self.queue_size = queue_size
        self.cond = threading.Condition()
        self.stopping = False
        self._publish = publish
        self._jobs: dict[str, Job] = {}
        self._queue: collections.deque[Job] = collections.deque()

    # -- queueing ---------------------------------------------------------------------------
    def submit(self, job: Job, write_folder: Callable[[], Path]) -> int:
        """Queue ``job`` once ``write_folder()`` has written its folder; return the number of
        jobs ahead of it, or ProtocolError (busy, shutting down) with nothing left on disk."""
        with self.cond:
            self.check_room()
        # Writing the folder may take a moment (large demonstrations): not under the lock.
        folder = write_folder()
        with self.cond:
            try:
                waiting = self.check_room()
            except ProtocolError:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            job.message = f"queued behind {waiting} job(s)"
            self._jobs[job.id] = job
            self._queue.append(job)
            self.record(job)
            self.cond.notify_all()
        return waiting

    def check_room(self) -> int:
        """The number of jobs waiting, or ProtocolError if no job may be added (caller holds
        the lock)."""
        if self.stopping:
            raise ProtocolError(ErrorCode.UNAVAILABLE, "the trainer is shutting down")
        waiting = len(self._queue)
        if waiting >= self.queue_size:
            raise ProtocolError(ErrorCode.BUSY, f"the job queue is full ({waiting} jobs waiting); "
                                "retry later")
        return waiting

    def take(self) -> Job | None:
        """The next queued job, now running (blocks until there is one); None once stopping."""
        with self.cond:
            self.cond.wait_for(lambda: self._queue or self.stopping)
            if self.stopping:
                return None
            job = self._queue.popleft()
            job.status, job.message = J.RUNNING, "starting the worker"
            self.record(job)
            return job

    def adopt(self, job: Job) -> None:
        """Know a job that is not queued (one a dead trainer left behind)."""
        with self.cond:
            self._jobs[job.id] = job

    def get(self, job_id: str) -> Job | None:
        return self._jobs.get(job_id)

    def telemetry(self) -> dict:
        """The queue and the running jobs, for the trainer's telemetry frame."""
        with self.cond:
            queued = [{"job": j.id, "skill": j.skill} for j in self._queue]
            running = [{"job": j.id, "skill": j.skill, "epoch": j.epoch, "epochs": j.epochs,
                        "loss": j.loss, "eta_s": j.eta_s} for j in self._jobs.values()
                       if j.status == J.RUNNING]
        return {"queued": queued, "running": running, "queue_size": self.queue_size}

    # -- state changes ----------------------------------------------------------------------
    def update(self, job: Job, **changes) -> None:
        """Set fields of a running job and record the change."""
        with self.cond:
            for name, value in changes.items():
                setattr(job, name, value)
            self.record(job)

    def finish(self, job: Job, status: str, message: str) -> None:
        """End a job (caller holds the lock)."""
        job.status, job.message = status, message
        job.eta_s = 0.0 if status == J.SUCCEEDED else None
        self.record(job)
        self.cond.notify_all()
        log.log(logging.INFO if status == J.SUCCEEDED else logging.WARNING, "job %s %s: %s",
                job.id, status, message)
        J.prune(self.jobs_root, KEEP_JOBS)

    def end_canceled(self, job: Job, stage: str) -> None:
        """End a job whose cancel flag is set (caller holds the lock): failed when the trainer
        is stopping (a shutdown is not the user's cancel), else canceled."""
        if self.stopping:
            self.finish(job, J.FAILED, SHUT_DOWN_DURING)
        else:
            self.finish(job, J.CANCELED, f"canceled while {stage}")

    def record(self, job: Job) -> None:
        """Write a status change to the job folder and publish it (caller holds the lock)."""
        J.write_json(job.folder / J.STATUS_FILE, job.progress())
        self.publish(job)

    def publish(self, job: Job) -> None:
        job.last_publish = time.monotonic()
        self._publish(job)

    # -- cancel and shutdown ------------------------------------------------------------------
    def cancel(self, job: Job) -> dict:
        """Cancel ``job``: a queued one is dropped, a running worker stopped; return its
        progress message once it has ended (or the grace period is over)."""
        with self.cond:
            if job.status in J.TERMINAL:
                return job.progress()
            job.cancel_requested = True
            if job in self._queue:
                self._queue.remove(job)
                self.finish(job, J.CANCELED, "canceled before it started")
                return job.progress()
            proc = job.proc
        if proc is not None:
            stop_process(proc)
        with self.cond:  # the runner records the end once the worker is gone
            self.cond.wait_for(lambda: job.status in J.TERMINAL, KILL_GRACE + 3.0)
        return job.progress()

    def shutdown(self) -> None:
        """Fail the queued jobs, stop the running workers and fail their jobs."""
        with self.cond:
            self.stopping = True
            running = [j for j in self._jobs.values() if j.status == J.RUNNING]
            for job in list(self._queue) + running:
                job.cancel_requested = True
            for job in list(self._queue):
                self.finish(job, J.FAILED, "the trainer shut down before the job started")
            self._queue.clear()
            self.cond.notify_all()
        for job in running:
            if job.proc is not None:
                stop_process(job.proc)
        with self.cond:
            self.cond.wait_for(lambda: all(j.status in J.TERMINAL for j in running),
                               KILL_GRACE + 3.0)
            for job in running:
                if job.status not in J.TERMINAL:
                    self.finish(job, J.FAILED, SHUT_DOWN_DURING)
