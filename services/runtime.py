"""What every service process shares: the session, liveliness, query workers, shutdown.

Zenoh runs callbacks on its own threads, so no service does real work inside one: each
queryable is a FIFO channel drained by a worker thread of ours. Every query is answered (a
reply or an error reply) and then dropped, so a caller never waits for a final reply that never
comes. A handler's exception becomes an error reply; the service keeps serving.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import uuid
from contextlib import contextmanager
from typing import Callable, Iterator

import zenoh

from protocol import ErrorCode, Keys, ProtocolError, encode, error_payload
from protocol.caps import check_size
from protocol.config import key_prefix, zenoh_config
from protocol.connect import open_session
from realtime import MAX_PRIORITY, check_priority, priority_from_env

log = logging.getLogger("rsds")

MSGPACK = zenoh.Encoding("application/msgpack")

Handler = Callable[[zenoh.Query], dict]


def setup_logging(level: str = "INFO") -> None:
    """Our loggers (``rsds.*``) at ``level``; libraries at WARNING whatever it is: numba's
    DEBUG output while compiling the fast path is tens of thousands of lines, and at DEBUG
    it made a skill server take minutes to start on a loaded machine."""
    logging.basicConfig(level=logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    log.setLevel(getattr(logging, level.upper(), logging.INFO))


def add_realtime_argument(parser) -> None:
    """``--realtime-priority N`` (default ``$RSDS_REALTIME_PRIORITY``, 0 = off): see
    realtime."""
    def priority(text: str) -> int:
        try:
            return check_priority(int(text))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer from 0 (off) to {MAX_PRIORITY}, "
                                             f"got {text!r}") from None

    try:
        default = priority_from_env()
    except ValueError as exc:
        parser.error(str(exc))
    parser.add_argument("--realtime-priority", type=priority, default=default, metavar="N",
                        help="run under SCHED_FIFO at priority N (1-98) for a 1 kHz loop; "
                             "needs root or CAP_SYS_NICE (default: $RSDS_REALTIME_PRIORITY or 0, "
                             "off)")


def instance_id() -> str:
    return uuid.uuid4().hex[:12]


def reply_ok(query: zenoh.Query, msg: dict) -> None:
    query.reply(query.key_expr, encode(msg), encoding=MSGPACK)


def reply_error(query: zenoh.Query, code: ErrorCode, message: str) -> None:
    query.reply_err(error_payload(code, message), encoding=MSGPACK)


def payload_of(query: zenoh.Query, key: str | None = None) -> bytes:
    """The request payload, or ProtocolError when a query carries none or more bytes than its
    key's cap (protocol/caps.py). ``key``: ``str(query.key_expr)`` if the caller has it."""
    payload = query.payload
    if payload is None:
        raise ProtocolError(ErrorCode.MALFORMED, "request has no payload (expected a msgpack map)")
    check_size(key or str(query.key_expr), len(payload))  # before copying or decoding it
    return payload.to_bytes()


def error_of(exc: Exception, query: zenoh.Query) -> tuple[ErrorCode, str]:
    """The error reply for an exception raised while handling ``query``: a ProtocolError's own
    code and sentence; anything else is a bug, logged and answered as ``internal``."""
    if isinstance(exc, ProtocolError):
        return exc.code, exc.message
    log.error("handler failed for %s", query.key_expr, exc_info=exc)
    return ErrorCode.INTERNAL, f"{type(exc).__name__}: {exc}"


def finish(query: zenoh.Query, *, msg: dict | None = None, error: tuple | None = None,
           payload: bytes | None = None) -> None:
    """Reply ``msg`` (or an already encoded ``payload``, or the error ``(code, sentence)``) and
    drop the query, whatever happens."""
    try:
        if error is not None:
            reply_error(query, *error)
        elif payload is not None:
            query.reply(query.key_expr, payload, encoding=MSGPACK)
        else:
            reply_ok(query, msg)
    except Exception:  # the caller may be gone (e.g. timed out); nothing left to tell it
        log.debug("could not reply to %s", query.key_expr, exc_info=True)
    finally:
        query.drop()


def answer(query: zenoh.Query, handler: Handler) -> None:
    """Run ``handler`` for one query and always reply and drop it. A request over its key's
    cap is refused first, also for handlers that ignore the payload."""
    try:
        if query.payload is not None:
            check_size(str(query.key_expr), len(query.payload))
        msg = handler(query)
    except Exception as exc:  # a bad request or a bug must not kill the service
        finish(query, error=error_of(exc, query))
        return
    finish(query, msg=msg)


class QueryWorker:
    """A queryable whose queries a dedicated thread answers, one at a time, in arrival order.

    A subclass may override ``_answer`` to reply its own way (e.g. several replies to one
    query), or ``_run`` to drain the channel its own way (``handler`` None)."""

    def __init__(self, session: zenoh.Session, key: str, handler: Handler | None, *,
                 complete: bool = False, capacity: int = 4096, name: str | None = None):
        self.key = key
        self._handler = handler
        self._queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(capacity),
                                                    complete=complete)
        self._channel = self._queryable.handler
        self._thread = threading.Thread(target=self._run, name=name or f"query:{key}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                query = self._channel.recv()
            except zenoh.ZError:  # channel closed: the queryable was undeclared
                return
            self._answer(query)

    def _answer(self, query: zenoh.Query) -> None:
        answer(query, self._handler)

    def close(self, timeout: float = 2.0) -> None:
        try:
            self._queryable.undeclare()
        except Exception:
            log.debug("undeclare failed for %s", self.key, exc_info=True)
        self._thread.join(timeout)


class Service:
    """A service process: one Zenoh session, a liveliness token, workers, a stop event."""

    def __init__(self, name: str, *, prefix: str | None = None, conf: zenoh.Config | None = None):
        self.name = name
        self.keys = Keys(prefix or key_prefix())
        self.instance = instance_id()
        # The service's name is its identity in a cell (its credentials, the router's rules).
        self._conf = conf if conf is not None else zenoh_config(role="service", identity=name)
        self.stop_event = threading.Event()
        self._closers: list[Callable[[], None]] = []
        self.session: zenoh.Session | None = None

    def __enter__(self) -> "Service":
        self.session = open_session(self._conf, identity=self.name)
        self._token = None
        return self

    def announce(self) -> None:
        """Declare the liveliness token: call once every queryable is declared, so that a peer
        that sees the token finds the service answering (``wait`` does it if not yet done)."""
        if self._token is None:
            key = self.keys.alive(self.name, self.instance)
            self._token = self.session.liveliness().declare_token(key)
            log.info("%s %s ready", self.name, self.instance)

    def __exit__(self, *exc) -> None:
        # Closers first (they may publish final statuses, e.g. jobs failed by a shutdown),
        # then the token, so that peers hear the last word before the service disappears.
        for close in reversed(self._closers):
            try:
                close()
            except Exception:
                log.debug("close failed", exc_info=True)
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                log.debug("token undeclare failed", exc_info=True)
        self.session.close()

    def serve(self, key: str, handler: Handler, *, complete: bool = False) -> QueryWorker:
        worker = QueryWorker(self.session, key, handler, complete=complete)
        self._closers.append(worker.close)
        return worker

    def on_close(self, fn: Callable[[], None]) -> None:
        self._closers.append(fn)

    def install_signal_handlers(self) -> None:
        """SIGTERM and SIGINT set the stop event, so ``wait()`` returns and sessions close."""
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.stop_event.set())

    def wait(self) -> None:
        self.announce()
        while not self.stop_event.wait(0.5):
            pass


@contextmanager
def running(service: Service) -> Iterator[Service]:
    with service:
        service.install_signal_handlers()
        log.info("%s %s up (prefix %s)", service.name, service.instance, service.keys.prefix)
        yield service
    log.info("%s %s down", service.name, service.instance)
