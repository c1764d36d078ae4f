"""A `sim.VelocitySource` that asks the skill server over Zenoh.

`submit` sends a query and returns at once; the reply arrives on a Zenoh thread, where it is
only decoded and handed over (no inference runs there). `poll` takes the newest answer.
"""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from services.protocol import Keys, decode, decode_array, encode, encode_array, parse_error


class RemoteVelocitySource:
    """Velocities of one skill from whichever skill server answers."""

    def __init__(self, session: zenoh.Session, keys: Keys, skill: str, *, timeout: float = 0.5):
        self._session = session
        self._key = keys.velocity(skill)
        self._timeout = timeout
        self._cond = threading.Condition()
        self._answer: np.ndarray | None = None
        self._sent = 0  # sequence number of the newest query
        self._answered = 0  # sequence number of the newest answer taken
        self.model_version: int | None = None
        self.last_error: str | None = None
        self.queries = 0

    def submit(self, x: np.ndarray) -> None:
        with self._cond:
            self._sent += 1
            seq = self._sent
        payload = encode({"x": encode_array(np.asarray(x, dtype=np.float64)[None, :])})
        self.queries += 1
        self._session.get(self._key, handler=lambda reply: self._on_reply(seq, reply),
                          payload=payload, timeout=self._timeout)

    def _on_reply(self, seq: int, reply: zenoh.Reply) -> None:
        try:
            if reply.ok is None:
                code, message = parse_error(reply.err.payload.to_bytes())
                self.last_error = f"skill server: [{code}] {message}"
                return
            msg = decode(reply.ok.payload.to_bytes(), required=("xdot", "model_version"))
            xdot = decode_array(msg["xdot"], "xdot").reshape(-1).copy()
        except Exception as exc:  # a bad reply is a missing answer, never a crash
            self.last_error = f"unreadable velocity reply: {exc}"
            return
        with self._cond:
            if seq <= self._answered:
                return  # an older query's answer after a newer one's: keep the newer
            self._answered = seq
            self._answer = xdot
            self.model_version = int(msg["model_version"])
            self._cond.notify_all()

    def poll(self, timeout: float = 0.0) -> np.ndarray | None:
        with self._cond:
            if self._answer is None and timeout > 0:
                self._cond.wait_for(lambda: self._answer is not None, timeout)
            answer, self._answer = self._answer, None
            return answer
