"""Velocity sources: where the executor gets a skill's desired velocity at a state.

A state x is (7,) = (px, py, pz, qx, qy, qz, qw); the answer xdot is (7,) = (linear m/s (3),
quaternion time derivative (4), tangent to S^3 at x's quaternion). States are in the
skill's own frame (the executor does the goal shift); the quaternion is on the hemisphere of
the skill's attractor.

The protocol has two calls so that a blocking function and an asynchronous network client
(a Zenoh `get`) fit the same loop:

    submit(x)           start a query for state x; returns at once. A new submit while one
                        is pending may supersede it (only the newest answer matters).
    poll(timeout)       the newest answer that arrived since the last poll, or None; waits
                        up to `timeout` seconds (0: never blocks) for one to arrive.
    poll_next(timeout)  (for a pipelined lock-step loop with several queries in flight) the
                        answer to the oldest query not yet answered, in the order they were
                        submitted, or None if it did not come within `timeout` seconds.

The executor calls both from its own thread only; give each execution its own source (or
drain it first), since an answer left over from an earlier execution would be taken as new.
An implementation may answer from other threads (a Zenoh reply callback) and must then guard
its hand-over (see `ThreadedSource`).
"""

from __future__ import annotations

import collections
import queue
import threading
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from .execution import MAX_PIPELINE_DEPTH

__all__ = ["VelocitySource", "FunctionSource", "ThreadedSource"]

VelocityFunction = Callable[[np.ndarray], np.ndarray]


@runtime_checkable
class VelocitySource(Protocol):
    def submit(self, x: np.ndarray) -> None: ...

    def poll(self, timeout: float = 0.0) -> np.ndarray | None: ...


class FunctionSource:
    """In-process, blocking: `submit` evaluates `fn(x)` at once, `poll` hands the result over
    (`poll_next` the answers in the order asked)."""

    def __init__(self, fn: VelocityFunction) -> None:
        self._fn = fn
        self._answers: collections.deque[np.ndarray] = collections.deque()
        self.queries = 0

    def submit(self, x: np.ndarray) -> None:
        self.queries += 1
        self._answers.append(np.asarray(self._fn(x), dtype=float))
        if len(self._answers) > MAX_PIPELINE_DEPTH:
            self._answers.popleft()

    def poll(self, timeout: float = 0.0) -> np.ndarray | None:
        answer = self._answers[-1] if self._answers else None
        self._answers.clear()
        return answer

    def poll_next(self, timeout: float = 0.0) -> np.ndarray | None:
        return self._answers.popleft() if self._answers else None


class ThreadedSource:
    """In-process, asynchronous: a worker thread evaluates `fn(x)`, like a remote server would.

    `latency_s` adds a delay to each answer. `paused` (an Event) makes the worker stop
    answering while set (queries are dropped), to test the executor's real-time fallback.
    Use as a context manager, or call `close()`.
    """

    def __init__(self, fn: VelocityFunction, *, latency_s: float = 0.0) -> None:
        self._fn = fn
        self._latency = float(latency_s)
        self._requests: queue.Queue = queue.Queue(maxsize=1)
        self._lock = threading.Lock()
        self._answer: np.ndarray | None = None
        self._stop = threading.Event()
        self.paused = threading.Event()
        self._arrived = threading.Condition(self._lock)
        self._worker = threading.Thread(target=self._serve, name="ThreadedSource", daemon=True)
        self._worker.start()

    def submit(self, x: np.ndarray) -> None:
        x = np.array(x, dtype=float)
        try:
            self._requests.put_nowait(x)
        except queue.Full:  # supersede the pending query with the newer state
            try:
                self._requests.get_nowait()
            except queue.Empty:
                pass
            self._requests.put_nowait(x)

    def poll(self, timeout: float = 0.0) -> np.ndarray | None:
        with self._arrived:
            if self._answer is None and timeout > 0.0:
                self._arrived.wait(timeout)
            answer, self._answer = self._answer, None
        return answer

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                x = self._requests.get(timeout=0.05)
            except queue.Empty:
                continue
            if self.paused.is_set():
                continue
            answer = np.asarray(self._fn(x), dtype=float)
            if self._latency > 0.0:
                self._stop.wait(self._latency)
            with self._arrived:
                self._answer = answer
                self._arrived.notify_all()

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=1.0)

    def __enter__(self) -> "ThreadedSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
