"""The queries of one client session, shared by `SkillClient` and the handles it makes.

`Execution` and `TrainingJob` follow what they were made for over the same Zenoh session as
the client that made them: they are given its `Transport` (never the client itself), which
sends a query and turns error replies into the client's exceptions, and closes every handle
still open when the client closes.
"""

from __future__ import annotations

import zenoh

from clients.errors import InvalidRequest, RequestTimeout, RSDSError, ServiceUnavailable, error_for
from protocol import Keys, decode, encode, parse_error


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

    def __init__(self, session: zenoh.Session, keys: Keys, timeout: float):
        self.session = session
        self.keys = keys
        self.timeout = check_timeout(timeout)
        self._open: set = set()  # executions and jobs holding subscribers, closed with us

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

    def alive(self, token: str) -> bool:
        """Whether a liveliness token (``keys.alive(...)``) is declared now."""
        replies = self.session.liveliness().get(token, timeout=self.timeout)
        return any(r.ok is not None for r in replies)

    # -- open handles -----------------------------------------------------------------------
    def track(self, handle) -> None:
        self._open.add(handle)

    def untrack(self, handle) -> None:
        self._open.discard(handle)

    def close(self) -> None:
        for handle in list(self._open):
            handle.close()  # undeclare callback subscribers first, or the session hangs at exit
        if not self.session.is_closed():
            self.session.close()
