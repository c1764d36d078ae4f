"""``rsds dashboard``: the cell live in a browser (viser), through the client library only.

    rsds dashboard                       http://127.0.0.1:8080 (this machine only)
    rsds dashboard --host 0.0.0.0        reachable from other machines (see docs/dashboard.md)

The page shows the Panda from the simulator's state, the tool frame, the goal (drag its
handle to shift a running execution), the path, the skill's demonstrations (when its server
knows them), the learned field, skills, training jobs, error plots and the services'
telemetry; its buttons execute, push, cancel and reset.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading

DEFAULT_HOST = "127.0.0.1"  # loopback: the page steers a robot, so it is private by default
DEFAULT_PORT = 8080


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds dashboard", description=__doc__.splitlines()[0])
    parser.add_argument("--host", default=DEFAULT_HOST,
                        help=f"address to bind (default {DEFAULT_HOST}; 0.0.0.0 for every "
                             "interface)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help=f"HTTP port (default {DEFAULT_PORT}; the next free one if taken)")
    parser.add_argument("--robot", default=os.environ.get("RSDS_ROBOT", "panda"))
    parser.add_argument("--timeout", type=float, default=5.0,
                        help="seconds each call to the cell may take (default 5)")
    parser.add_argument("--log-level", default=os.environ.get("RSDS_LOG_LEVEL", "INFO"))
    args = parser.parse_args(argv)
    if not 0 < args.port < 65536:
        parser.error("--port must be in 1-65535")
    logging.basicConfig(level=getattr(logging, args.log_level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)  # a line per frame otherwise
    import viser  # slow imports after the arguments are checked

    from apps.dashboard.app import Dashboard
    from clients import SkillClient

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with SkillClient(timeout=args.timeout) as client:
        server = viser.ViserServer(host=args.host, port=args.port, label="RSDS cell",
                                   verbose=False)
        try:
            dashboard = Dashboard(client, server, robot=args.robot)
            print(f"rsds dashboard at http://{args.host}:{server.get_port()} "
                  f"(robot {args.robot}; Ctrl-C stops it)", flush=True)
            dashboard.run(stop)
        finally:
            server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
