"""The queries of one client session, shared by `SkillClient` and the handles it makes.

`Execution` and `TrainingJob` follow what they were made for over the same Zenoh session as
the client that made them: they are given its `Transport` (never the client itself), which
sends a query and turns error replies into the client's exceptions, and closes every handle
still open when the client closes. `VelocityCall` reads the replies of the 1 kHz velocity query.
"""

from __future__ import annotations

import numpy as np
import zenoh

from clients.errors import InvalidRequest, RequestTimeout, RSDSError, ServiceUnavailable, error_for
from protocol import Keys, ProtocolError, TrailingArray, decode, decode_array, encode, parse_error

MAX_QUERIERS = 256  # declared queriers kept per client (one per skill and timeout in use)


def check_timeout(timeout) -> float:
    """``timeout`` as seconds in (0, 3600), or InvalidRequest."""
    number = isinstance(timeout, (int, float)) and not isinstance(timeout, bool)
    if not number or not (0 < timeout < 3600):
        raise InvalidRequest(f"timeout must be a number of seconds in (0, 3600), got {timeout!r}")
    return float(timeout)


class Transport:
    """A Zenoh session, its key expressions and default timeout, and the handles open on it.

    Package-level: made by `SkillClient`; a user never builds one.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, timeout: float, *,
                 client_mode: bool = False):
        self.session = session
        self.keys = keys
        self.timeout = check_timeout(timeout)
        self.client_mode = client_mode  # Zenoh client mode: every query goes through a router
        self._open: set = set()  # executions and jobs holding subscribers, closed with us
        self._queriers: dict[tuple[str, float], zenoh.Querier] = {}  # (key, timeout) -> querier

    def timeout_or_default(self, timeout: float | None) -> float:
        return self.timeout if timeout is None else check_timeout(timeout)

    def request(self, key: str, msg: dict | bytes, timeout: float | None = None, *,
                every: bool = False):
        """One query (a message, or its encoded payload); the first successful reply (or all
        of them with ``every``). An error reply raises the exception for its code."""
        payload = msg if isinstance(msg, bytes) else encode(msg)
        target = zenoh.QueryTarget.ALL if every else zenoh.QueryTarget.BEST_MATCHING
        replies = self.session.get(key, payload=payload, timeout=self.timeout_or_default(timeout),
                                   target=target)
        oks, errors = [], []
        for reply in replies:
            if reply.ok is not None:
                try:
                    oks.append(decode(reply.ok.payload.to_bytes()))
                except ValueError as exc:
                    errors.append(RSDSError(f"unreadable reply from {key}: {exc}"))
                    continue
                if not every:
                    break
            else:
                errors.append(error_for(*parse_error(reply.err.payload.to_bytes())))
        if every:
            if not oks and errors and not all(isinstance(e, RequestTimeout) for e in errors):
                raise errors[0]
            return oks
        if oks:
            return oks[0]
        if errors:
            raise errors[0]
        raise ServiceUnavailable(f"no service answers {key}")

    def querier(self, key: str, timeout: float | None = None) -> zenoh.Querier:
        """A querier declared once for ``key`` and its timeout, reused by every later call: a
        1 kHz loop then skips what ``session.get`` does per call (parsing the key expression,
        building the query's options, finding the routes)."""
        timeout = self.timeout_or_default(timeout)
        querier = self._queriers.get((key, timeout))
        if querier is None:
            if len(self._queriers) >= MAX_QUERIERS:  # bounded: a caller cycling keys or timeouts
                self._queriers.pop(next(iter(self._queriers))).undeclare()
            querier = self.session.declare_querier(key, target=zenoh.QueryTarget.BEST_MATCHING,
                                                   timeout=timeout)
            self._queriers[(key, timeout)] = querier
        return querier

    def ask(self, querier: zenoh.Querier, payload: bytes) -> bytes:
        """One query through a declared querier: the first successful reply's payload; an
        error reply raises the exception for its code (as ``request`` does)."""
        error = None
        for reply in querier.get(payload=payload):
            ok = reply.ok
            if ok is not None:
                return ok.payload.to_bytes()
            if error is None:
                error = error_for(*parse_error(reply.err.payload.to_bytes()))
        if error is not None:
            raise error
        raise ServiceUnavailable(f"no service answers {querier.key_expr}")

    def alive(self, token: str) -> bool:
        """Whether a liveliness token (``keys.alive(...)``) is declared now."""
        replies = self.session.liveliness().get(token, timeout=self.timeout)
        return any(r.ok is not None for r in replies)

    def linked(self) -> bool:
        """False while a client-mode session has no router (the host's router restarts and
        the session reconnects by itself, deploy/service.json5): then nothing answers, and
        that says nothing about the services."""
        return not self.client_mode or bool(list(self.session.info.routers_zid()))

    # -- open handles -----------------------------------------------------------------------
    def track(self, handle) -> None:
        self._open.add(handle)

    def untrack(self, handle) -> None:
        self._open.discard(handle)

    def close(self) -> None:
        for handle in list(self._open):
            handle.close()  # undeclare callback subscribers first, or the session hangs at exit
        for querier in self._queriers.values():
            try:
                querier.undeclare()
            except zenoh.ZError:  # the session is already closed: nothing left to undeclare
                pass
        self._queriers.clear()
        if not self.session.is_closed():
            self.session.close()


class VelocityCall:
    """What the velocity queries of one skill reuse (`SkillClient.velocity`): its key, and the
    reply head of the last model version decoded in full (`protocol.TrailingArray`): a reply
    with that head is read without decoding it again; a new model version (or shape) gives a
    new head, which is decoded and checked in full."""

    def __init__(self, key: str):
        self.key = key
        self._tail = TrailingArray("xdot")
        self._version = 0  # the model version of the remembered head (the head holds it)

    def read(self, reply: bytes, shape: tuple) -> tuple[np.ndarray, int]:
        """(velocities of ``shape``, a writable copy; the model version) of a reply payload."""
        xdot = self._tail.read(reply, shape)
        if xdot is not None:
            return xdot, self._version
        try:
            msg = decode(reply, required=("xdot", "model_version"))
            xdot = decode_array(msg["xdot"], "xdot")
            version = int(msg["model_version"])
        except (ProtocolError, TypeError, ValueError) as exc:
            raise RSDSError(f"unreadable reply from {self.key}: {exc}") from None
        if xdot.shape != tuple(shape):
            raise RSDSError(f"server answered shape {xdot.shape} for states of shape {shape}")
        if xdot.dtype == np.float64 and self._tail.remember(reply, xdot.shape):
            self._version = version
        return xdot.copy(), version
