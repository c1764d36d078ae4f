"""A `sim.VelocitySource` that asks the skill server over Zenoh.

`submit` sends a query and returns at once; `poll` takes the newest answer. Replies land in
each query's own FIFO channel, which the control thread reads itself (`try_recv`, or a
blocking `recv` in lock-step): no callback, no hand-over between threads, which on a busy
machine costs more than the round trip itself (measured: 1.9 ms against 0.7 ms per lock-step
tick with a Zenoh callback and a condition variable). The queries go through a querier
declared once (`close` undeclares it), and a reply with the head of the last one decoded in
full is read without decoding (`protocol.TrailingArray`): the loop's own CPU a query is what
the lock-step simulator's real-time factor is made of (docs/performance.md).
"""

from __future__ import annotations

import time

import numpy as np
import zenoh

from protocol import Keys, TrailingArray, decode, decode_array, encode_with_array, parse_error
from sim import MAX_PIPELINE_DEPTH


class RemoteVelocitySource:
    """Velocities of one skill from whichever skill server answers. One thread uses it."""

    def __init__(self, session: zenoh.Session, keys: Keys, skill: str, *, timeout: float = 0.5,
                 meter=None):
        self._meter = meter  # services.telemetry.LoopMeter, or None: telemetry off
        self._key = keys.velocity(skill)
        # Consolidation off: each reply is delivered as it comes, so with replica skill servers
        # the first answer is used at once (Zenoh's default, "latest", holds every reply until
        # all replicas have answered, and a killed one until its link closes).
        # Congestion control DROP: a query is worthless a few ms later, and queries are
        # non-droppable by default: a router whose queue toward a cut link has filled can then
        # block in routing them (up to its wait_before_close, 5 s), the copy for a replica on a
        # working link too (docs/reliability.md "Replicas"); dropped, the copy for the cut
        # link costs nothing.
        self._querier = session.declare_querier(
            self._key, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE,
            congestion_control=zenoh.CongestionControl.DROP)
        self._pending: list = []  # (reply channel, sent at) of the queries in flight, oldest first
        self._tail = TrailingArray("xdot")
        self._shape: tuple = ()  # of the states sent, (1, n): the replies have it too
        self.model_version: int | None = None
        self._tail_version: int | None = None  # the model version of the remembered head
        self.last_error: str | None = None
        self.queries = 0

    def close(self) -> None:
        """Undeclare the querier (idempotent; the queries still in flight end at their
        timeout). Nothing can be sent after."""
        self._pending.clear()
        try:
            self._querier.undeclare()
        except zenoh.ZError:  # undeclared already, or the session is closed
            pass

    def submit(self, x: np.ndarray) -> None:
        state = np.ascontiguousarray(x, dtype=np.float64)[None, :]
        self._shape = state.shape
        self.queries += 1
        self._pending.append((self._querier.get(payload=encode_with_array({}, "x", state)),
                              time.perf_counter()))
        # a query that old is superseded anyway (no pipeline is deeper); Zenoh ends it at its
        # timeout
        del self._pending[:-MAX_PIPELINE_DEPTH]

    def poll(self, timeout: float = 0.0) -> np.ndarray | None:
        """The newest answer (queries older than it are dropped), or None. With ``timeout`` > 0
        block on the newest query until it answers or ends (its own Zenoh timeout bounds it)."""
        for i in range(len(self._pending) - 1, -1, -1):
            answer = self._take(i, block=False)
            if answer is not None:
                return answer
        if timeout > 0 and self._pending:
            return self._take(len(self._pending) - 1, block=True)
        return None

    def poll_next(self, timeout: float = 0.0) -> np.ndarray | None:
        """The answer to the oldest query in flight (a pipelined lock-step loop takes them in
        order), blocking until it answers or ends; None if it ended without an answer."""
        if not self._pending:
            return None
        return self._take(0, block=timeout > 0, stale=False)

    def _take(self, i: int, block: bool, stale: bool | None = None) -> np.ndarray | None:
        channel, sent = self._pending[i]
        try:
            reply = channel.recv() if block else channel.try_recv()
        except zenoh.ZError:  # the query ended without (another) reply
            del self._pending[i]
            if self._meter is not None:
                self._meter.lost += 1
            return None
        if reply is None:
            return None
        answer = self._read(reply)
        if answer is not None:
            if self._meter is not None:  # stale: a newer query was already on its way
                stale = i < len(self._pending) - 1 if stale is None else stale
                self._meter.answer(time.perf_counter() - sent, stale)
            del self._pending[: i + 1]  # this query and every older one are settled
        return answer

    def _read(self, reply: zenoh.Reply) -> np.ndarray | None:
        try:
            if reply.ok is None:
                code, message = parse_error(reply.err.payload.to_bytes())
                self.last_error = f"skill server: [{code}] {message}"
                return None
            payload = reply.ok.payload.to_bytes()
            xdot = self._tail.read(payload, self._shape)
            if xdot is not None:
                self.model_version = self._tail_version
                return xdot.reshape(-1)
            msg = decode(payload, required=("xdot", "model_version"))
            xdot = decode_array(msg["xdot"], "xdot")
            version = int(msg["model_version"])
        except Exception as exc:  # a bad reply is a missing answer, never a crash
            self.last_error = f"unreadable velocity reply: {exc}"
            return None
        if xdot.dtype == np.float64 and xdot.shape == self._shape and self._tail.remember(
                payload, xdot.shape):
            self._tail_version = version
        self.model_version = version
        return xdot.reshape(-1).copy()
