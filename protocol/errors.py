"""Error codes carried by error replies (``reply_err``)."""

from __future__ import annotations

import enum


class ErrorCode(str, enum.Enum):
    """Machine-readable error codes; each error reply also carries a human sentence."""

    MALFORMED = "malformed"  # not msgpack, not a map, a field of the wrong type
    UNSUPPORTED_VERSION = "unsupported_version"  # schema version we do not speak
    INVALID_ARGUMENT = "invalid_argument"  # well-formed but wrong: shape, NaN, off-manifold
    NOT_FOUND = "not_found"  # unknown skill, goal or job
    BUSY = "busy"  # a queue is full; retry later
    UNAVAILABLE = "unavailable"  # a peer the service needs is not there
    INTERNAL = "internal"  # a bug on the serving side; the service keeps serving
    # Never sent by a service: Zenoh's own error reply when no answer came in time
    # (``parse_error`` maps it), so that a client can map every error reply by code.
    TIMEOUT = "timeout"


class ProtocolError(ValueError):
    """A message that cannot be accepted, with the code and sentence for the error reply."""

    def __init__(self, code: ErrorCode, message: str):
        super().__init__(message)
        self.code = ErrorCode(code)
        self.message = message

    def __repr__(self) -> str:
        return f"ProtocolError({self.code.value!r}, {self.message!r})"
