"""A bare Zenoh echo queryable: the floor under our own overhead in bench_zenoh_rtt.py.

It uses the same pattern as our services (a FIFO channel drained by a thread of ours) but does
no decoding and no computing: it replies with the request's payload.
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh

from protocol.config import zenoh_config
from protocol.connect import open_session
from realtime import priority_from_env, set_realtime_priority


def main(key: str) -> int:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    priority = priority_from_env()
    if priority:  # as the skill server does, so that both run alike
        set_realtime_priority(priority)
    with open_session(zenoh_config(role="service")) as session:
        queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(1024))
        channel = queryable.handler

        def serve():
            while True:
                try:
                    query = channel.recv()
                except zenoh.ZError:
                    return
                try:
                    payload = query.payload.to_bytes() if query.payload is not None else b""
                    query.reply(query.key_expr, payload)
                finally:
                    query.drop()

        worker = threading.Thread(target=serve, daemon=True)
        worker.start()
        stop.wait()
        queryable.undeclare()
        worker.join(2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
