"""The trainer process: training jobs over Zenoh, run one at a time in worker subprocesses.

Queryables (docs/trainer.md):
  <prefix>/train                  {skill, manifold, demos, settings}
                                  -> {job, status, position, trainer, settings}
  <prefix>/train/<job>/progress   -> the job's newest progress message
  <prefix>/train/<job>/cancel     -> the job's status after the cancel
  <prefix>/store/<skill>          -> {skill, version, model: bytes} the newest stored model
                                     ('*': one reply a skill; store_query.py)
Publishers:
  <prefix>/train/<job>/progress   {job, status, epoch, epochs, loss, eta_s, message,
                                   model_version?}, <= ~10 Hz
  <prefix>/model/<skill>          the new model file's bytes, once stored

A job's life: checked at submission (validation.py), written to its job folder (jobs.py),
queued (board.py), trained by ``python -m services.trainer.worker FOLDER`` (supervision.py)
whose stdout carries JSON progress lines (events.py) and which measures the success rate of the
file it wrote (a heavy rollout: in the worker, so a cancel stops it and this process stays
responsive), validated here (model_check.py: the file loads, finite weights, the success rate
above the threshold), installed in the model store as version max+1 (services/model_store.py)
and published (release.py). A restarted trainer fails the jobs its predecessor left
(recovery.py).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
import time
from pathlib import Path

import torch
import zenoh

from protocol import ErrorCode, ProtocolError, decode
from services.model_store import ModelStore
from services.runtime import Service, payload_of, running, setup_logging
from services.telemetry import start_publisher
from services.trainer import jobs as J
from services.trainer.board import Job, JobBoard
from services.trainer.events import apply_event, parse_event
from services.trainer.model_check import ModelInvalid, validate_model
from services.trainer.recovery import recover
from services.trainer.release import Publisher
from services.trainer.store_query import StoreQueryable, is_name
from services.trainer.supervision import end_worker, log_tail, start_worker, stop_process
from services.trainer.validation import check_submission

log = logging.getLogger("rsds.trainer")

SERVICE = "trainer"


class Trainer:
    """Training jobs over one service session."""

    def __init__(self, service: Service, store: ModelStore, jobs_root: Path, *,
                 concurrency: int = 1, queue_size: int = 8):
        self.service = service
        self.store = store
        self.publisher = Publisher(service)
        self.board = JobBoard(jobs_root, self.publisher.progress, queue_size=queue_size)
        recover(self.board)
        store.clean_temporaries()
        keys = service.keys
        service.serve(keys.train(), self._submit)
        service.serve(keys.train_any_progress(), self._progress_query)
        service.serve(keys.train_any_cancel(), self._cancel)
        service.on_close(StoreQueryable(service, store).close)
        self._runners = [threading.Thread(target=self._run_jobs, name=f"job-runner-{i}",
                                          daemon=True) for i in range(concurrency)]
        for t in self._runners:
            t.start()
        service.on_close(self.board.shutdown)
        start_publisher(service, lambda period_s: self.board.telemetry())

    # -- queries ------------------------------------------------------------------------
    def _submit(self, query: zenoh.Query) -> dict:
        sub = check_submission(decode(payload_of(query), required=("skill", "manifold", "demos")))
        job_id = time.strftime("%Y%m%d-%H%M%S") + "-" + os.urandom(4).hex()
        job = Job(job_id, sub.skill, self.board.jobs_root / job_id, sub.settings,
                  epochs=sub.settings["epochs"])

        def write_folder() -> Path:
            return J.create_job(self.board.jobs_root, job_id, skill=sub.skill,
                                manifold=sub.manifold.spec(), demos=sub.demos,
                                settings=sub.settings, trainer=self.service.instance)

        waiting = self.board.submit(job, write_folder)
        log.info("job %s: %s, %d demonstrations on %s, settings %s", job_id, sub.skill,
                 len(sub.demos), sub.manifold, json.dumps(sub.settings, sort_keys=True))
        return {"job": job_id, "skill": sub.skill, "status": J.QUEUED, "position": waiting,
                "trainer": self.service.instance, "settings": sub.settings}

    def _job_id(self, query: zenoh.Query) -> str:
        return self.service.keys.name_at(str(query.key_expr), 1)

    def _progress_query(self, query: zenoh.Query) -> dict:
        job_id = self._job_id(query)
        job = self.board.get(job_id)
        if job is not None:
            return job.progress()
        status = J.read_status(self.board.jobs_root / job_id) if is_name(job_id) else None
        if status is None:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"unknown job {job_id!r}")
        return status

    def _cancel(self, query: zenoh.Query) -> dict:
        job = self.board.get(self._job_id(query))
        if job is None:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"unknown job {self._job_id(query)!r}")
        return self.board.cancel(job)

    # -- running ------------------------------------------------------------------------
    def _run_jobs(self) -> None:
        while (job := self.board.take()) is not None:
            try:
                self._run(job)
            except Exception as exc:  # a bug here must fail the job, not the runner
                log.exception("job %s failed in the trainer", job.id)
                with self.board.cond:
                    self.board.finish(job, J.FAILED,
                                      f"trainer error: {type(exc).__name__}: {exc}")

    def _run(self, job: Job) -> None:
        board = self.board
        proc = start_worker(job.folder)  # this thread lives until the worker has ended
        with board.cond:
            job.proc = proc
            if job.cancel_requested:  # canceled between dequeue and start
                stop_process(proc)
        error = None
        for line in proc.stdout:
            event = parse_event(line)
            if event is not None:
                error = apply_event(board, job, event) or error
        rc = end_worker(proc, job.folder)
        with board.cond:
            job.proc = None
            if job.cancel_requested:
                board.end_canceled(job, "training")
                return
            if rc != 0 or error is not None:
                detail = error or f"the worker exited with status {rc}{log_tail(job.folder)}"
                board.finish(job, J.FAILED, f"training failed: {detail}")
                return
            job.message, job.eta_s = "validating the model", None
            board.record(job)
        self._validate_and_release(job)

    def _validate_and_release(self, job: Job) -> None:
        board, rate = self.board, job.success_rate
        try:
            model = validate_model(job.folder / J.MODEL_FILE, success_rate=rate,
                                   min_success_rate=job.settings["min_success_rate"])
        except ModelInvalid as exc:
            with board.cond:
                board.finish(job, J.FAILED, f"model refused: {exc}")
            return
        with board.cond:
            if job.cancel_requested:
                board.end_canceled(job, "validating")
                return
        version, path = self.publisher.release(self.store, job.skill, model)
        log.info("job %s: %s version %d stored at %s (success rate %.3f) and published", job.id,
                 job.skill, version, path, rate)
        with board.cond:
            job.model_version = version
            board.finish(job, J.SUCCEEDED,
                         f"version {version} stored and published (success rate {rate:.3f})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds serve trainer",
                                     description=__doc__.splitlines()[0])
    first = os.environ.get("RSDS_MODELS", "var/models").split(os.pathsep)[0]
    parser.add_argument("--store", type=Path, default=Path(first),
                        help="model store folder (default: the first entry of $RSDS_MODELS, "
                             "else var/models)")
    parser.add_argument("--jobs", type=Path, default=Path(os.environ.get("RSDS_JOBS", "var/jobs")),
                        help="job folders (default: $RSDS_JOBS or var/jobs)")
    parser.add_argument("--concurrency", type=int,
                        default=int(os.environ.get("RSDS_TRAIN_CONCURRENCY", "1")),
                        help="jobs trained at once (default 1)")
    parser.add_argument("--queue", type=int, default=int(os.environ.get("RSDS_TRAIN_QUEUE", "8")),
                        help="jobs that may wait; more are refused as busy (default 8)")
    parser.add_argument("--log-level", default=os.environ.get("RSDS_LOG_LEVEL", "INFO"))
    args = parser.parse_args(argv)
    if args.concurrency < 1 or args.queue < 0:
        parser.error("--concurrency must be >= 1 and --queue >= 0")
    setup_logging(args.log_level)
    torch.set_num_threads(int(os.environ.get("RSDS_TORCH_THREADS", "1")))
    with running(Service(SERVICE)) as service:
        Trainer(service, ModelStore(args.store), args.jobs, concurrency=args.concurrency,
                queue_size=args.queue)
        log.info("store %s, jobs %s, %d at a time, queue of %d", args.store, args.jobs,
                 args.concurrency, args.queue)
        service.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
