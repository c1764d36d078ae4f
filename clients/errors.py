"""Typed exceptions of the client library."""

from __future__ import annotations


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


def error_for(code: str, message: str) -> RSDSError:
    """The exception for an error reply's code."""
    cls = {
        "not_found": SkillNotFound,
        "malformed": InvalidRequest,
        "unsupported_version": InvalidRequest,
        "invalid_argument": InvalidRequest,
        "busy": ServiceUnavailable,
        "unavailable": ServiceUnavailable,
        "timeout": RequestTimeout,
    }.get(code, RemoteError)
    return cls(f"[{code}] {message}")
