"""The trainer process: training jobs over Zenoh, run one at a time in worker subprocesses.

Queryables (docs/trainer.md):
  <prefix>/train                  {skill, manifold, demos, settings} -> {job, status, position, trainer}
  <prefix>/train/<job>/progress   -> the job's newest progress message
  <prefix>/train/<job>/cancel     -> the job's status after the cancel
  <prefix>/store/<skill>          -> {skill, version, model: bytes} the newest stored model ('*': one reply a skill)
Publishers:
  <prefix>/train/<job>/progress   {job, status, epoch, epochs, loss, eta_s, message, model_version?}, <= ~10 Hz
  <prefix>/model/<skill>          the new model file's bytes, once stored

A job's life: checked at submission (validation.py), written to its job folder (jobs.py),
queued, trained by ``python -m services.trainer.worker FOLDER`` whose stdout carries JSON
progress lines and which measures the success rate of the file it wrote (a heavy rollout: in
the worker, so a cancel stops it and this process stays responsive), validated here (the file
loads, finite weights, the success rate above the threshold), installed in the model store as
version max+1 (store.py), published.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
import zenoh

from protocol import ErrorCode, ProtocolError, decode, encode
from services.runtime import MSGPACK, Service, payload_of, reply_error, running, setup_logging
from services.trainer import jobs as J
from services.trainer.store import ModelStore
from services.trainer.validation import (
    check_demos,
    check_manifold,
    check_settings,
    check_skill,
    decode_demos,
)

log = logging.getLogger("rsds.trainer")

SERVICE = "trainer"
PUBLISH_PERIOD = 0.1  # s: progress at most ~10 Hz; status changes are published at once
KILL_GRACE = 2.0  # s between SIGTERM and SIGKILL of a canceled worker
KEEP_JOBS = 100  # finished job folders kept on disk
_REPO = Path(__file__).resolve().parents[2]


class ModelInvalid(ValueError):
    """A trained model that must not be stored, with the reason."""


def validate_model(path: Path, *, success_rate: float | None, min_success_rate: float):
    """Load a trained model file and check it: the file (models.load_model: format, shapes,
    finite values, velocity probe), every tensor of its state finite, and the success rate the
    worker measured on this file at least ``min_success_rate``. Returns the model."""
    import models

    try:
        model = models.load_model(path)
    except (ValueError, OSError) as exc:
        raise ModelInvalid(f"the trained model file does not load: {exc}") from None
    for name, tensor in list(model.state_dict().items()):
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise ModelInvalid(f"the trained model has non-finite values in {name}")
    if success_rate is None:
        raise ModelInvalid("the worker reported no success rate")
    if not success_rate >= min_success_rate:
        raise ModelInvalid(f"success rate {success_rate:.3f} on {model.metadata.get('success_starts')} sampled "
                           f"starts is below the threshold {min_success_rate:g}")
    return model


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
               "epochs": self.epochs, "loss": self.loss, "eta_s": self.eta_s, "message": self.message}
        if self.model_version is not None:
            msg["model_version"] = self.model_version
        return msg


class Trainer:
    """Training jobs over one service session."""

    def __init__(self, service: Service, store: ModelStore, jobs_root: Path, *, concurrency: int = 1,
                 queue_size: int = 8):
        self.service = service
        self.store = store
        self.jobs_root = Path(jobs_root)
        self.queue_size = queue_size
        self._jobs: dict[str, Job] = {}
        self._queue: collections.deque[Job] = collections.deque()
        self._cond = threading.Condition()
        self._stopping = False
        self._valid: dict[str, bool] = {}  # sha256 of a stored file -> whether it loads
        keys = service.keys
        self._recover()
        store.clean_temporaries()
        service.serve(keys.train(), self._submit)
        service.serve(f"{keys.prefix}/train/*/progress", self._progress_query)
        service.serve(keys.train_any_cancel(), self._cancel)
        self._store_worker = _MultiReplyWorker(service.session, keys.model_fetch_any(), self._fetch)
        service.on_close(self._store_worker.close)
        self._runners = [threading.Thread(target=self._run_jobs, name=f"job-runner-{i}", daemon=True)
                         for i in range(concurrency)]
        for t in self._runners:
            t.start()
        service.on_close(self._shutdown)

    # -- submission ---------------------------------------------------------------------
    def _submit(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query), required=("skill", "manifold", "demos"))
        skill = check_skill(msg["skill"])
        settings = check_settings(msg.get("settings"))
        manifold = check_manifold(msg["manifold"])
        demos = check_demos(decode_demos(msg["demos"]), manifold, settings["goal_tolerance"])
        job_id = time.strftime("%Y%m%d-%H%M%S") + "-" + os.urandom(4).hex()
        with self._cond:
            self._check_room()
        # Writing the folder may take a moment (large demonstrations): not under the lock.
        folder = J.create_job(self.jobs_root, job_id, skill=skill, manifold=manifold.spec(), demos=demos,
                              settings=settings, trainer=self.service.instance)
        with self._cond:
            try:
                waiting = self._check_room()
            except ProtocolError:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            job = Job(job_id, skill, folder, settings, epochs=settings["epochs"],
                      message=f"queued behind {waiting} job(s)")
            self._jobs[job_id] = job
            self._queue.append(job)
            self._record(job)
            self._cond.notify_all()
        log.info("job %s: %s, %d demonstrations on %s, settings %s", job_id, skill, len(demos), manifold,
                 json.dumps(settings, sort_keys=True))
        return {"job": job_id, "skill": skill, "status": J.QUEUED, "position": waiting,
                "trainer": self.service.instance, "settings": settings}

    def _check_room(self) -> int:
        """The number of jobs waiting, or ProtocolError if no job may be added (caller holds the lock)."""
        if self._stopping:
            raise ProtocolError(ErrorCode.UNAVAILABLE, "the trainer is shutting down")
        waiting = len(self._queue)
        if waiting >= self.queue_size:
            raise ProtocolError(ErrorCode.BUSY, f"the job queue is full ({waiting} jobs waiting); retry later")
        return waiting

    def _job(self, query: zenoh.Query) -> Job | None:
        job_id = self.service.keys.name_at(str(query.key_expr), 1)
        return self._jobs.get(job_id)

    def _progress_query(self, query: zenoh.Query) -> dict:
        job = self._job(query)
        if job is not None:
            return job.progress()
        job_id = self.service.keys.name_at(str(query.key_expr), 1)
        status = J.read_status(self.jobs_root / job_id) if _safe_chunk(job_id) else None
        if status is None:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"unknown job {job_id!r}")
        return status

    def _cancel(self, query: zenoh.Query) -> dict:
        job = self._job(query)
        if job is None:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"unknown job {self.service.keys.name_at(str(query.key_expr), 1)!r}")
        with self._cond:
            if job.status in J.TERMINAL:
                return job.progress()
            job.cancel_requested = True
            if job in self._queue:
                self._queue.remove(job)
                self._finish(job, J.CANCELED, "canceled before it started")
                return job.progress()
            proc = job.proc
        if proc is not None:
            _stop_process(proc)
        with self._cond:  # the runner records CANCELED once the worker is gone
            self._cond.wait_for(lambda: job.status in J.TERMINAL, KILL_GRACE + 3.0)
        return job.progress()

    # -- running ------------------------------------------------------------------------
    def _run_jobs(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._stopping)
                if self._stopping:
                    return
                job = self._queue.popleft()
                job.status, job.message = J.RUNNING, "starting the worker"
                self._record(job)
            try:
                self._run(job)
            except Exception as exc:  # a bug here must fail the job, not the runner
                log.exception("job %s failed in the trainer", job.id)
                with self._cond:
                    self._finish(job, J.FAILED, f"trainer error: {type(exc).__name__}: {exc}")

    def _run(self, job: Job) -> None:
        # fork+exec of a fresh interpreter (no Python runs in between, so the open Zenoh session
        # is never used by a forked child). The worker's PR_SET_PDEATHSIG follows this thread,
        # which lives until the worker has ended.
        env = dict(os.environ, RSDS_TRAINER_PID=str(os.getpid()))
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO), env.get("PYTHONPATH")) if p)
        with open(job.folder / J.LOG_FILE, "wb") as err:
            proc = subprocess.Popen([sys.executable, "-m", "services.trainer.worker", str(job.folder.resolve())],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, env=env)
        (job.folder / J.PID_FILE).write_text(str(proc.pid))
        with self._cond:
            job.proc = proc
            if job.cancel_requested:  # canceled between dequeue and start
                _stop_process(proc)
        error = None
        for line in proc.stdout:
            event = _parse_event(line)
            if event is None:
                continue
            kind = event.get("event")
            if kind == "progress":
                self._on_progress(job, event)
            elif kind == "started":
                with self._cond:
                    job.message = "training"
                    self._record(job)
            elif kind == "validating":
                with self._cond:
                    job.message, job.eta_s = "measuring the success rate", None
                    self._record(job)
            elif kind == "validated":
                try:
                    job.success_rate = float(event["success_rate"])
                except (KeyError, TypeError, ValueError):
                    pass
            elif kind == "error":
                error = str(event.get("message", "unknown error"))[:500]
        proc.stdout.close()
        rc = proc.wait()
        (job.folder / J.PID_FILE).unlink(missing_ok=True)
        with self._cond:
            job.proc = None
            if job.cancel_requested:
                if self._stopping:  # a shutdown is not the user's cancel
                    self._finish(job, J.FAILED, "the trainer shut down during the job")
                else:
                    self._finish(job, J.CANCELED, "canceled while training")
                return
            if rc != 0 or error is not None:
                detail = error or f"the worker exited with status {rc}{_log_tail(job.folder)}"
                self._finish(job, J.FAILED, f"training failed: {detail}")
                return
            job.message, job.eta_s = "validating the model", None
            self._record(job)
        self._validate_and_install(job)

    def _on_progress(self, job: Job, event: dict) -> None:
        try:
            epoch, elapsed = int(event["epoch"]), float(event["elapsed"])
            loss = float(event["loss"])
        except (KeyError, TypeError, ValueError):
            return
        with self._cond:
            job.epoch, job.loss = epoch, loss
            job.eta_s = elapsed / max(epoch, 1) * max(job.epochs - epoch, 0)
            now = time.monotonic()
            if now - job.last_publish >= PUBLISH_PERIOD or epoch >= job.epochs:
                self._publish(job)

    def _validate_and_install(self, job: Job) -> None:
        s = job.settings
        rate = job.success_rate
        try:
            model = validate_model(job.folder / J.MODEL_FILE, success_rate=rate,
                                   min_success_rate=s["min_success_rate"])
        except ModelInvalid as exc:
            with self._cond:
                self._finish(job, J.FAILED, f"model refused: {exc}")
            return
        with self._cond:
            if job.cancel_requested:
                self._finish(job, J.FAILED if self._stopping else J.CANCELED,
                             "the trainer shut down during the job" if self._stopping else "canceled while validating")
                return
        import models

        model.metadata["skill"] = job.skill

        def file_bytes(version: int) -> bytes:
            model.metadata["version"] = version
            return models.model_to_bytes(model)

        version, path = self.store.install(job.skill, file_bytes)
        data = path.read_bytes()
        self.service.session.put(self.service.keys.model(job.skill), data)
        log.info("job %s: %s version %d stored at %s (success rate %.3f) and published", job.id, job.skill,
                 version, path, rate)
        with self._cond:
            job.model_version = version
            self._finish(job, J.SUCCEEDED, f"version {version} stored and published (success rate {rate:.3f})")

    # -- bookkeeping (callers hold self._cond) -------------------------------------------
    def _finish(self, job: Job, status: str, message: str) -> None:
        job.status, job.message, job.eta_s = status, message, (0.0 if status == J.SUCCEEDED else None)
        self._record(job)
        self._cond.notify_all()
        log.log(logging.INFO if status == J.SUCCEEDED else logging.WARNING, "job %s %s: %s", job.id, status, message)
        J.prune(self.jobs_root, KEEP_JOBS)

    def _record(self, job: Job) -> None:
        """Publish a status change and write it to the job folder (what a restart reads)."""
        J.write_json(job.folder / J.STATUS_FILE, job.progress())
        self._publish(job)

    def _publish(self, job: Job) -> None:
        job.last_publish = time.monotonic()
        try:
            self.service.session.put(self.service.keys.train_progress(job.id), encode(job.progress()),
                                     encoding=MSGPACK)
        except Exception:  # the session is closing
            log.debug("could not publish progress of %s", job.id, exc_info=True)

    def _recover(self) -> None:
        """Jobs a dead trainer left unfinished are failed, and their folders say so."""
        for folder in J.unfinished(self.jobs_root):
            status = J.read_status(folder) or {}
            try:
                spec = J.read_json(folder / J.JOB_FILE)
            except (OSError, ValueError):
                continue
            job = Job(folder.name, str(spec.get("skill", "")), folder, spec.get("settings", {}),
                      epoch=int(status.get("epoch") or 0), epochs=int(status.get("epochs") or 0))
            self._jobs[job.id] = job
            (folder / J.PID_FILE).unlink(missing_ok=True)
            with self._cond:
                self._finish(job, J.FAILED, f"the trainer stopped while the job was {status.get('status', 'queued')}")

    def _shutdown(self) -> None:
        with self._cond:
            self._stopping = True
            running_jobs = [j for j in self._jobs.values() if j.status == J.RUNNING]
            for job in list(self._queue) + running_jobs:
                job.cancel_requested = True
            for job in list(self._queue):
                self._finish(job, J.FAILED, "the trainer shut down before the job started")
            self._queue.clear()
            self._cond.notify_all()
        for job in running_jobs:
            if job.proc is not None:
                _stop_process(job.proc)
        with self._cond:
            self._cond.wait_for(lambda: all(j.status in J.TERMINAL for j in running_jobs), KILL_GRACE + 3.0)
            for job in running_jobs:
                if job.status not in J.TERMINAL:
                    self._finish(job, J.FAILED, "the trainer shut down during the job")

    # -- the model store ----------------------------------------------------------------
    def _fetch(self, query: zenoh.Query) -> None:
        name = self.service.keys.name_at(str(query.key_expr), 1)
        skills = self.store.skills() if name == "*" else [name]
        found = False
        for skill in skills:
            if not _safe_chunk(skill):
                continue
            newest = self.store.newest(skill, valid=self._loads)
            if newest is None:
                continue
            version, data = newest
            query.reply(self.service.keys.model_fetch(skill),
                        encode({"skill": skill, "version": version, "model": data, "trainer": self.service.instance}),
                        encoding=MSGPACK)
            found = True
        if not found and name != "*":
            raise ProtocolError(ErrorCode.NOT_FOUND, f"no stored model for skill {name!r}; stored: "
                                f"{', '.join(self.store.skills()) or 'none'}")


    def _loads(self, data: bytes) -> bool:
        """Whether stored bytes load as a model (cached: a store file never changes)."""
        import hashlib

        import models

        digest = hashlib.sha256(data).hexdigest()
        if digest not in self._valid:
            try:
                models.model_from_bytes(data)
                self._valid[digest] = True
            except Exception as exc:
                log.warning("stored model refused for serving (%d bytes): %s", len(data), exc)
                self._valid[digest] = False
        return self._valid[digest]


class _MultiReplyWorker:
    """A queryable whose handler sends its own replies (several per query); errors as for
    services.runtime.QueryWorker."""

    def __init__(self, session: zenoh.Session, key: str, handler):
        self._queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(256))
        self._handler = handler
        self._thread = threading.Thread(target=self._run, name=f"query:{key}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                query = self._queryable.handler.recv()
            except zenoh.ZError:
                return
            try:
                self._handler(query)
            except ProtocolError as exc:
                _try(reply_error, query, exc.code, exc.message)
            except Exception as exc:
                log.exception("store query failed for %s", query.key_expr)
                _try(reply_error, query, ErrorCode.INTERNAL, f"{type(exc).__name__}: {exc}")
            finally:
                query.drop()

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception:
            pass
        self._thread.join(2.0)


def _try(fn, *args) -> None:
    try:
        fn(*args)
    except Exception:
        log.debug("could not reply", exc_info=True)


def _safe_chunk(name: str) -> bool:
    from protocol.keys import check_name

    try:
        check_name("name", name)
        return True
    except ValueError:
        return False


def _parse_event(line: bytes) -> dict | None:
    if len(line) > 65536:
        return None
    try:
        event = json.loads(line)
    except ValueError:
        return None
    return event if isinstance(event, dict) else None


def _stop_process(proc: subprocess.Popen) -> None:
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


def _log_tail(folder: Path, lines: int = 3) -> str:
    try:
        tail = (folder / J.LOG_FILE).read_text(errors="replace").strip().splitlines()[-lines:]
    except OSError:
        return ""
    return (": " + " | ".join(tail))[:500] if tail else ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds serve trainer", description=__doc__.splitlines()[0])
    first = os.environ.get("RSDS_MODELS", "var/models").split(os.pathsep)[0]
    parser.add_argument("--store", type=Path, default=Path(first),
                        help="model store folder (default: the first entry of $RSDS_MODELS, else var/models)")
    parser.add_argument("--jobs", type=Path, default=Path(os.environ.get("RSDS_JOBS", "var/jobs")),
                        help="job folders (default: $RSDS_JOBS or var/jobs)")
    parser.add_argument("--concurrency", type=int, default=int(os.environ.get("RSDS_TRAIN_CONCURRENCY", "1")),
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
        Trainer(service, ModelStore(args.store), args.jobs, concurrency=args.concurrency, queue_size=args.queue)
        log.info("store %s, jobs %s, %d at a time, queue of %d", args.store, args.jobs, args.concurrency, args.queue)
        service.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
