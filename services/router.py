"""``rsds serve router``: a cell host's Zenoh router, which is the Zenoh library's own router
mode (a session opened with ``mode: "router"``); nothing of the routing is ours.

One router per host (the deployment ROS 2 over Zenoh uses): the host's processes connect to it
in client mode over loopback, and it connects to the other hosts' routers, over TLS between
hosts. It is also where the cell's rules are enforced: every link authenticates with a user
and password from the router's ``dictionary_file``, and its ``access_control`` says which
identity may publish models, answer robot keys, and so on (deploy/*/router.json5;
docs/protocol.md "Security"). This process adds only the checks a person needs: the rules
must name every user of the dictionary (so nobody falls through to the default), and a
configured peer router that stays unreachable is logged with the reason.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import threading
from pathlib import Path

import zenoh

from protocol.config import ConfigError, endpoints, key_prefix, mode, zenoh_config
from protocol.connect import diagnose, open_session
from protocol.keys import Keys

log = logging.getLogger("rsds.router")

ENV_ROUTER_CONFIG = "RSDS_ROUTER_CONFIG"
ENV_ACCESS_CONTROL = "RSDS_ACCESS_CONTROL"
DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
DEFAULT_ROUTER_CONFIG = DEPLOY / "one-host/router.json5"
DEFAULT_ACCESS_CONTROL = DEPLOY / "access_control.json5"
IDENTITY = "router"
LINK_CHECK_PERIOD = 5.0  # s between checks that every configured peer router is linked


def dictionary_users(conf: zenoh.Config) -> list[str]:
    path = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
    if not path:
        return []
    users = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if line.strip():
            user, sep, password = line.strip().partition(":")
            if not sep or not user or not password:
                raise ConfigError(f"dictionary_file {path} line {n}: expected 'user:password'")
            users.append(user)
    return users


def add_rules(conf: zenoh.Config, path: str) -> None:
    """Insert the ``access_control`` block of ``path`` (unless the router file has its own)."""
    if json.loads(conf.get_json("access_control")).get("enabled"):
        return
    try:
        rules = zenoh.Config.from_file(path).get_json("access_control")
    except zenoh.ZError as exc:
        raise ConfigError(f"access control file {path} (--access-control or "
                          f"${ENV_ACCESS_CONTROL}) does not parse: {exc}") from None
    conf.insert_json5("access_control", rules)


def check_rules(conf: zenoh.Config) -> None:
    """Every user of the dictionary must be a subject of the access-control rules: the rules
    deny by identity, so a user they do not name would be allowed everything."""
    acl = json.loads(conf.get_json("access_control"))
    users = dictionary_users(conf)
    if not acl.get("enabled"):
        if users:
            log.warning("access_control is off: every authenticated user may do everything")
        return
    named = {u for subject in acl.get("subjects") or [] for u in subject.get("usernames") or []}
    missing = [u for u in users if u not in named]
    if missing:
        raise ConfigError(f"dictionary_file users {missing} are in no access_control subject; "
                          "add each to the subject of its role (deploy/one-host/router.json5)")


def unlinked(session: zenoh.Session, conf: zenoh.Config) -> list[str]:
    """The configured peer routers this router has no link to."""
    linked = {str(link.dst).split("/", 1)[-1] for link in session.info.links()}
    missing = []
    for endpoint in endpoints(conf, "connect"):
        host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
        try:
            host = socket.gethostbyname(host.strip("[]"))
        except OSError:
            pass
        if f"{host}:{port}" not in linked:
            missing.append(endpoint)
    return missing


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds serve router", description=__doc__.split("\n")[0])
    parser.add_argument("--config", default=os.environ.get(ENV_ROUTER_CONFIG)
                        or str(DEFAULT_ROUTER_CONFIG),
                        help=f"router config (default ${ENV_ROUTER_CONFIG} or "
                             f"{DEFAULT_ROUTER_CONFIG})")
    parser.add_argument("--access-control", default=os.environ.get(ENV_ACCESS_CONTROL)
                        or str(DEFAULT_ACCESS_CONTROL),
                        help="json5 file with the access_control block (default "
                             f"${ENV_ACCESS_CONTROL} or {DEFAULT_ACCESS_CONTROL})")
    parser.add_argument("--log-level", default=os.environ.get("RSDS_LOG_LEVEL", "INFO"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    conf = zenoh_config(role="router", path=args.config, identity=IDENTITY)
    if mode(conf) != "router":
        raise ConfigError(f"{args.config}: mode is {mode(conf)!r}; a router config needs "
                          "mode: \"router\"")
    add_rules(conf, args.access_control)
    check_rules(conf)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with open_session(conf, identity=IDENTITY) as session:
        # `rsds health router` (the compose healthcheck) looks for this token
        token = session.liveliness().declare_token(
            Keys(key_prefix()).alive(IDENTITY, str(session.info.zid())))
        log.info("router %s up: listening on %s, peer routers %s", session.info.zid(),
                 endpoints(conf, "listen"), endpoints(conf, "connect") or "none")
        reported: list[str] = []
        while not stop.wait(LINK_CHECK_PERIOD):
            missing = unlinked(session, conf)
            if missing != reported:  # say it when it changes, not every period
                for endpoint in missing:
                    log.warning("no link to peer router %s yet: %s", endpoint,
                                diagnose(conf, IDENTITY, "no link", connect=[endpoint]))
                if not missing:
                    log.info("linked to every peer router")
                reported = missing
        token.undeclare()
    log.info("router down")
    return 0
