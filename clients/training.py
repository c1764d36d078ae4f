"""Training jobs: submit demonstrations to the trainer, follow progress, get the new version.

    job = client.train("angle", demos, manifold="S2", epochs=500)
    for p in job:                      # progress events until the job ends
        print(p.epoch, p.epochs, p.loss, p.eta_s)
    version = job.result(timeout=600)  # the new model version, or TrainingFailed

Imports no torch: demonstrations are numpy arrays, the manifold a spec (see docs/trainer.md).
"""

from __future__ import annotations

import queue
import re
import threading
import time
from dataclasses import dataclass
from typing import Iterator

import numpy as np
import zenoh

from clients.errors import InvalidRequest, RequestTimeout, RSDSError, ServiceUnavailable
from clients.transport import Transport
from protocol import JOB_TERMINAL, JobStatus, decode, encode_array

POLL_PERIOD = 1.0  # s: without news, ask the trainer (a lost sample must not hang a wait)
# s that asking finds neither the trainer nor its token, while our session is linked, before the
# job counts as failed with its trainer: one query can fail in the instant a router dies, before
# the session sees its link gone.
TRAINER_GONE_AFTER = 1.0


class TrainingFailed(RSDSError):
    """The job ended failed or canceled; ``progress`` is its last progress event."""

    def __init__(self, message: str, progress: "Progress"):
        super().__init__(message)
        self.progress = progress


class TrainingCanceled(TrainingFailed):
    """The job was canceled."""


@dataclass(frozen=True)
class Progress:
    """One progress event of a job. ``eta_s``: estimated seconds of training left."""

    job: str
    status: str  # queued | running | succeeded | failed | canceled
    epoch: int
    epochs: int
    loss: float | None
    eta_s: float | None
    message: str
    model_version: int | None = None

    @property
    def done(self) -> bool:
        return self.status in JOB_TERMINAL

    @classmethod
    def from_msg(cls, msg: dict) -> "Progress":
        loss, eta = msg.get("loss"), msg.get("eta_s")
        version = msg.get("model_version")
        return cls(str(msg["job"]), str(msg["status"]), int(msg.get("epoch") or 0),
                   int(msg.get("epochs") or 0),
                   None if loss is None else float(loss), None if eta is None else float(eta),
                   str(msg.get("message", "")), None if version is None else int(version))


class TrainingJob:
    """A submitted training job. Made by `SkillClient.train`; do not build one yourself.

    Follows the job's progress publications and its trainer's liveliness token: if the
    trainer dies, the job ends ``failed``. ``transport``: the client's
    `clients.transport.Transport`.
    """

    def __init__(self, transport: Transport, job: str, skill: str, trainer: str, first: Progress):
        self._transport = transport
        self.id = job
        self.skill = skill
        self.trainer = trainer
        self._cond = threading.Condition()
        self._latest = first
        self._silent_since: float | None = None  # when asking first found no trainer
        self._events: queue.Queue[Progress] = queue.Queue()
        self._events.put(first)
        session = transport.session
        self._progress_key = transport.keys.train_progress(job)
        self._trainer_token = transport.keys.alive("trainer", trainer)
        liveliness = session.liveliness()
        self._subs = [session.declare_subscriber(self._progress_key, self._on_progress),
                      liveliness.declare_subscriber(self._trainer_token, self._on_trainer)]
        transport.track(self)
        # it may have gone before we subscribed; but a fresh session's liveliness query can
        # also come back empty before the token's declaration reached it, so a missing token
        # is confirmed by asking the trainer for the job (`_poll`: gone only if nothing
        # answers and the token stays missing, TRAINER_GONE_AFTER)
        if not transport.alive(self._trainer_token):
            self._poll()

    # -- events (Zenoh threads: decode and store only) -------------------------------------
    def _on_progress(self, sample) -> None:
        try:
            self._update(Progress.from_msg(decode(sample.payload.to_bytes())))
        except Exception:
            return

    def _on_trainer(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._trainer_gone()

    def _trainer_gone(self) -> None:
        p = self._latest
        self._update(Progress(self.id, JobStatus.FAILED.value, p.epoch, p.epochs, p.loss, None,
                              f"the trainer {self.trainer} is gone (its liveliness token ended)"))

    def _update(self, p: Progress) -> None:
        with self._cond:
            if self._latest.done or p == self._latest:  # the first terminal status is final
                return
            self._latest = p
            self._cond.notify_all()
        self._events.put(p)

    # -- the user's side -------------------------------------------------------------------
    def progress(self, *, refresh: bool = False) -> Progress:
        """The newest progress event; with ``refresh``, asked of the trainer first."""
        if refresh and not self.done:
            self._poll()
        return self._latest

    @property
    def done(self) -> bool:
        return self._latest.done

    def __iter__(self) -> Iterator[Progress]:
        """Progress events as they come, ending with the terminal one."""
        while True:
            try:
                p = self._events.get(timeout=POLL_PERIOD)
            except queue.Empty:
                self._poll()
                continue
            yield p
            if p.done:
                return

    def result(self, timeout: float | None = None) -> int:
        """Wait for the end (at most ``timeout`` s; default forever) and return the new model
        version. Raises TrainingFailed (TrainingCanceled) if the job did not succeed and
        RequestTimeout if it is still running at the deadline."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._latest.done, POLL_PERIOD)
                p = self._latest
            if not p.done:
                self._poll()
                p = self._latest
            if p.done:
                self.close()
                if p.status == JobStatus.SUCCEEDED.value:
                    return int(p.model_version)
                cls = TrainingCanceled if p.status == JobStatus.CANCELED.value else TrainingFailed
                raise cls(f"training job {self.id} ({self.skill}) {p.status}: {p.message}", p)
            if deadline is not None and time.monotonic() > deadline:
                raise RequestTimeout(f"training job {self.id} still {p.status} after {timeout} s "
                                     f"(epoch {p.epoch}/{p.epochs})")

    def cancel(self) -> Progress:
        """Cancel the job (a queued job never starts; a running worker is killed)."""
        msg = self._transport.request(self._transport.keys.train_cancel(self.id), {}, 10.0)
        self._update(Progress.from_msg(msg))
        return self._latest

    def _poll(self) -> None:
        if not self._transport.linked():  # a query now would only wait out its timeout
            self._silent_since = None
            return
        try:
            msg = self._transport.request(self._progress_key, {}, None)
        except ServiceUnavailable:  # no trainer answers for the job any more
            self._unanswered()
            return
        except RSDSError:
            return
        self._silent_since = None
        try:
            self._update(Progress.from_msg(msg))
        except (KeyError, TypeError, ValueError):
            pass

    def _unanswered(self) -> None:
        """Nothing answered for the job: its trainer is gone if its token is too, for
        TRAINER_GONE_AFTER, and our session is linked (a restarting router takes every token
        with it; the session reconnects by itself, deploy/service.json5)."""
        if self.done or self._transport.alive(self._trainer_token) or not self._transport.linked():
            self._silent_since = None
            return
        now = time.monotonic()
        self._silent_since = self._silent_since or now
        if now - self._silent_since >= TRAINER_GONE_AFTER:
            self._trainer_gone()

    def close(self) -> None:
        subs, self._subs = self._subs, []
        for sub in subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._transport.untrack(self)

    def __repr__(self) -> str:
        p = self._latest
        return f"<TrainingJob {self.id} {self.skill} {p.status} {p.epoch}/{p.epochs}>"


# -- submission helpers (used by SkillClient.train) ----------------------------------------
_FACTOR = re.compile(r"^(R|S)(\d+)$")


def manifold_spec(manifold) -> dict:
    """A manifold spec from a spec dict, an object with ``spec()``, or a name such as
    ``"S2"``, ``"R3"`` or ``"R3xS3"``."""
    if isinstance(manifold, dict):
        return manifold
    if hasattr(manifold, "spec") and callable(manifold.spec):
        return manifold.spec()
    if isinstance(manifold, str):
        factors = []
        for part in manifold.split("x"):
            m = _FACTOR.match(part.strip())
            if not m:
                raise InvalidRequest(f"manifold {manifold!r}: use names like 'S2', 'R3', 'R3xS3' "
                                     "or a spec dict")
            kind = "euclidean" if m.group(1) == "R" else "sphere"
            factors.append({"type": kind, "dim": int(m.group(2))})
        return factors[0] if len(factors) == 1 else {"type": "product", "factors": factors}
    raise InvalidRequest("manifold must be a spec dict, a name like 'S2' or have spec(); "
                         f"got {type(manifold).__name__}")


def demos_message(demos) -> list[dict]:
    """The wire form of demonstrations. Each item is one of:

    - a (positions (T, n), velocities (T, n)) pair, or a {positions, velocities} map;
    - a recording without velocities: a (positions (T, n), times (T,)) pair, a
      {positions, times} or {positions, rate_hz} map, or a `clients.teach.Demonstration`.
      The trainer computes the velocities (skills/preprocess.py, docs/trainer.md).

    Only the form is checked here; the trainer checks the rest."""
    if isinstance(demos, tuple) and len(demos) == 2 and np.ndim(demos[0]) == 2:
        raise InvalidRequest("demos must be a list of (positions, velocities) pairs; "
                             "wrap a single pair in a list")
    try:
        items = list(demos)
    except TypeError:
        raise InvalidRequest("demos must be a list of (positions, velocities) pairs") from None
    return [_demo_message(i, d) for i, d in enumerate(items)]


def _demo_message(i: int, d) -> dict:
    if hasattr(d, "poses") and hasattr(d, "times"):  # a recorded Demonstration
        d = {"positions": d.poses, "times": d.times}
    if not isinstance(d, dict):
        try:
            x, second = d
        except (TypeError, ValueError):
            raise InvalidRequest(f"demonstration {i} must be a (positions, velocities) or "
                                 "(positions, times) pair") from None
        d = {"positions": x, "times" if np.ndim(second) == 1 else "velocities": second}
    out = {}
    for name in ("positions", "velocities", "times"):
        if d.get(name) is not None:
            try:
                a = np.ascontiguousarray(np.asarray(d[name], dtype=np.float64))
            except (TypeError, ValueError):
                raise InvalidRequest(f"demonstration {i}: {name} must be numeric") from None
            out[name] = encode_array(a)
    if d.get("rate_hz") is not None:
        out["rate_hz"] = float(d["rate_hz"])
    if "positions" not in out or len(out) < 2:
        raise InvalidRequest(f"demonstration {i} needs positions and one of velocities, "
                             "times or rate_hz")
    return out
