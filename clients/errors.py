"""Typed exceptions of the client library."""

from __future__ import annotations

from protocol import ErrorCode


class RSDSError(Exception):
    """Base of every error the client raises."""


class SkillNotFound(RSDSError, KeyError):
    """The skill (or goal, or job) is not hosted by any reachable service."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class InvalidRequest(RSDSError, ValueError):
    """The request was refused: the message says which field and why."""


class ServiceUnavailable(RSDSError, ConnectionError):
    """No service answers this request (none is running, or none is reachable)."""


class RequestTimeout(RSDSError, TimeoutError):
    """A service was there but did not answer within the timeout."""


class RemoteError(RSDSError, RuntimeError):
    """The service failed while handling a valid request (a bug on its side); it keeps serving."""


# The exception for each protocol error code (protocol/errors.py); a code this client does
# not know (a newer service) is the service's failure.
_EXCEPTIONS: dict[ErrorCode, type[RSDSError]] = {
    ErrorCode.NOT_FOUND: SkillNotFound,
    ErrorCode.MALFORMED: InvalidRequest,
    ErrorCode.UNSUPPORTED_VERSION: InvalidRequest,
    ErrorCode.INVALID_ARGUMENT: InvalidRequest,
    ErrorCode.BUSY: ServiceUnavailable,
    ErrorCode.UNAVAILABLE: ServiceUnavailable,
    ErrorCode.TIMEOUT: RequestTimeout,
    ErrorCode.INTERNAL: RemoteError,
}


def error_for(code: str, message: str) -> RSDSError:
    """The exception for an error reply's code (as ``protocol.parse_error`` returns it)."""
    try:
        cls = _EXCEPTIONS[ErrorCode(code)]
    except ValueError:
        cls = RemoteError
    return cls(f"[{code}] {message}")
