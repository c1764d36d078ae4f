"""Open a Zenoh session, and when that fails say which setting is wrong and what to do.

Zenoh reports every failed open the same way ("Unable to connect to any of ..."); a person
needs to know whether the router is down, the credentials are wrong, the certificate does not
match or the port is taken. After a failure this module probes the endpoints itself (a TCP
connect, a TLS handshake with the configured CA, a bind) to tell them apart.
"""

from __future__ import annotations

import json
import os
import socket
import ssl

import zenoh

from protocol.config import ConfigError, credentials_source, endpoint_variables, endpoints, mode

PROBE_TIMEOUT = 2.0  # s
# Zenoh's thread pools, as the zenoh-runtime crate reads them from $ZENOH_RUNTIME when a
# process opens its first session. Its default gives five pools (app, acc, net, rx, tx) threads
# of their own, and a query wakes threads of several of them on each side: a bare echo server
# made 10 context switches per query. Every pool handed over to one worker thread halves those
# and Zenoh's CPU time per query, and takes about a fifth off the round trip
# (docs/performance.md, "Zenoh's threads and idle CPUs"). Our callbacks only hand data over, so
# one thread is enough. Routers keep Zenoh's pools (they forward for a whole host), and a
# $ZENOH_RUNTIME set by the user wins ('()' restores Zenoh's default).
RUNTIME_ENV = "ZENOH_RUNTIME"
ONE_WORKER_RUNTIME = ("(app: (worker_threads: 1), acc: (handover: app), net: (handover: app), "
                      "rx: (handover: app), tx: (handover: app))")


def open_session(conf: zenoh.Config, *, identity: str | None = None) -> zenoh.Session:
    """``zenoh.open(conf)``, or ConfigError with the diagnosis of why it could not open.

    The process's first session of a service or client sets Zenoh's thread pools to
    ``ONE_WORKER_RUNTIME`` unless ``$ZENOH_RUNTIME`` is set; the variable is only set while the
    session opens, so that the processes this one starts (a router among them) do not inherit
    it."""
    ours = mode(conf) != "router" and RUNTIME_ENV not in os.environ
    if ours:
        os.environ[RUNTIME_ENV] = ONE_WORKER_RUNTIME
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ConfigError(diagnose(conf, identity, str(exc))) from None
    finally:
        if ours:
            del os.environ[RUNTIME_ENV]


def diagnose(conf: zenoh.Config, identity: str | None, error: str, *,
             connect: list[str] | None = None) -> str:
    """One paragraph: what failed, the setting, what to do. ``connect``: probe only these
    endpoints (a router's unlinked peers), not the listen ones."""
    listen_var, connect_var = endpoint_variables(mode(conf) == "router")
    for endpoint in endpoints(conf, "listen") if connect is None else []:
        problem = _bind_problem(endpoint)
        if problem:
            return (f"cannot listen on {endpoint} (listen/endpoints or ${listen_var}): "
                    f"{problem}; stop what holds the port or choose another")
    connect = endpoints(conf, "connect") if connect is None else connect
    for endpoint in connect:
        proto, host, port = _split(endpoint)
        try:
            socket.create_connection((host, port), PROBE_TIMEOUT).close()
        except OSError as exc:
            return (f"the router at {endpoint} cannot be reached (connect/endpoints or "
                    f"${connect_var}): {exc.strerror or exc}; start it (rsds up router) "
                    "or fix the address")
        if proto == "tls":
            problem = _tls_problem(conf, host, port)
            if problem:
                return (f"TLS to {endpoint} failed: {problem}; check transport/link/tls "
                        "(root_ca_certificate and this host's certificate, made by "
                        "deploy/make-certs.sh) and that the certificate names this address")
    if connect:
        user = json.loads(conf.get_json("transport/auth/usrpwd/user"))
        who = f"user {user!r}" if user else "no credentials"
        return (f"the router at {', '.join(connect)} is reachable but refused the session "
                f"({who}, from {credentials_source(identity)}): check the user and password "
                "against the router's dictionary_file")
    return f"Zenoh could not open a {mode(conf)} session: {error}"


def _split(endpoint: str) -> tuple[str, str, int]:
    proto, rest = endpoint.split("/", 1)
    host, port = rest.rsplit(":", 1)
    return proto, host.strip("[]"), int(port)


def _bind_problem(endpoint: str) -> str | None:
    proto, host, port = _split(endpoint)
    if port == 0 or proto not in ("tcp", "tls"):
        return None
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            return exc.strerror or str(exc)
    return None


def _tls_problem(conf: zenoh.Config, host: str, port: int) -> str | None:
    tls = json.loads(conf.get_json("transport/link/tls"))
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        if tls.get("root_ca_certificate"):
            context.load_verify_locations(tls["root_ca_certificate"])
        if tls.get("connect_certificate"):
            context.load_cert_chain(tls["connect_certificate"], tls.get("connect_private_key"))
    except (OSError, ssl.SSLError) as exc:
        return f"cannot load this host's certificate files: {exc}"
    try:
        with socket.create_connection((host, port), PROBE_TIMEOUT) as raw, \
                context.wrap_socket(raw, server_hostname=host):
            pass  # wrap_socket does the handshake, which is what is tested
    except ssl.SSLCertVerificationError as exc:
        return f"the router's certificate does not verify: {exc.verify_message}"
    except (OSError, ssl.SSLError) as exc:
        return f"handshake failed: {exc}"
    return None
