"""Zenoh session configuration: one json5 file, overridable by ``RSDS_ZENOH_CONFIG``.

The packaged default (``protocol/zenoh.json5``) is the single-host stack: peers on loopback,
no authentication. A cell of several hosts uses the files in ``deploy/`` (one router per host,
the host's processes in client mode connected to it; docs/services.md "Cells"), with these
environment variables filling what differs from host to host:

- ``RSDS_ZENOH_LISTEN``, ``RSDS_ZENOH_CONNECT``: comma-separated endpoints replacing the file's;
  for the router ``RSDS_ROUTER_LISTEN``, ``RSDS_ROUTER_CONNECT`` (so one shell can set both).
- ``RSDS_CELL_DIR`` (default ``var/cell``): this host's secrets. Relative paths of the file's
  ``transport/auth/usrpwd/dictionary_file`` and ``transport/link/tls/*`` are read there, and
  each process's credentials from ``credentials/<identity>`` (one line ``user:password``).
- ``RSDS_ZENOH_USER`` and ``RSDS_ZENOH_PASSWORD``: credentials from the environment instead.

Credentials never come from the command line (it is visible to every user of the host).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import zenoh

from protocol.keys import DEFAULT_PREFIX

ENV_CONFIG = "RSDS_ZENOH_CONFIG"
ENV_PREFIX = "RSDS_PREFIX"
ENV_LISTEN = "RSDS_ZENOH_LISTEN"
ENV_CONNECT = "RSDS_ZENOH_CONNECT"
ENV_ROUTER_LISTEN = "RSDS_ROUTER_LISTEN"
ENV_ROUTER_CONNECT = "RSDS_ROUTER_CONNECT"
ENV_CELL_DIR = "RSDS_CELL_DIR"
ENV_USER = "RSDS_ZENOH_USER"
ENV_PASSWORD = "RSDS_ZENOH_PASSWORD"
DEFAULT_CONFIG = Path(__file__).with_name("zenoh.json5")
DEFAULT_CELL_DIR = "var/cell"

ROLES = ("service", "client", "router")
# proto/address:port, the address a name, IPv4 or [IPv6]; port 0 = any free port.
_ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})$")
_SECRET_FILES = ("transport/auth/usrpwd/dictionary_file",
                 *(f"transport/link/tls/{k}" for k in (
                     "root_ca_certificate", "listen_private_key", "listen_certificate",
                     "connect_private_key", "connect_certificate")))


class ConfigError(ValueError):
    """A setting that cannot work; the message names the setting and what to do."""


def config_path() -> Path:
    """The config file in force: ``$RSDS_ZENOH_CONFIG`` if set, else the packaged default."""
    path = os.environ.get(ENV_CONFIG)
    return Path(path) if path else DEFAULT_CONFIG


def key_prefix() -> str:
    """The key prefix in force: ``$RSDS_PREFIX`` if set, else ``DEFAULT_PREFIX``."""
    return os.environ.get(ENV_PREFIX, DEFAULT_PREFIX)


def cell_dir() -> Path:
    return Path(os.environ.get(ENV_CELL_DIR) or DEFAULT_CELL_DIR)


def check_endpoint(endpoint: object, setting: str) -> str:
    """``endpoint`` if it parses as ``proto/address:port``, else ConfigError naming ``setting``."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint) \
            or int(endpoint.rsplit(":", 1)[1]) > 65535:
        raise ConfigError(f"{setting}: endpoint {endpoint!r} does not parse; write it as "
                          "tcp/ADDRESS:PORT or tls/ADDRESS:PORT, e.g. 'tcp/127.0.0.1:7447'")
    return endpoint


def _env_endpoints(name: str) -> list[str] | None:
    text = os.environ.get(name)
    if text is None:
        return None
    return [check_endpoint(e.strip(), f"${name}") for e in text.split(",") if e.strip()]


def zenoh_config(*, role: str = "service", endpoint: str | None = None,
                 path: str | os.PathLike | None = None, identity: str | None = None
                 ) -> zenoh.Config:
    """Build the session config.

    role: ``"service"`` listens and connects (see zenoh.json5); ``"client"`` only connects;
    ``"router"`` is a cell's router (deploy/*/router.json5).
    endpoint: replaces every endpoint of the file, e.g. ``"tcp/127.0.0.1:7500"``.
    identity: whose credentials to use (``credentials/<identity>`` in ``$RSDS_CELL_DIR``).
    """
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    path = Path(path) if path is not None else config_path()
    if not path.is_file():
        raise ConfigError(f"Zenoh config {path} does not exist "
                          f"(set {ENV_CONFIG} to a json5 file)")
    try:
        conf = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise ConfigError(f"Zenoh config {path} ({ENV_CONFIG}) does not parse: {exc}") from None
    _apply_endpoints(conf, path, endpoint, router=role == "router")
    if role == "client":
        connect = set(endpoints(conf, "connect"))
        listen = [e for e in endpoints(conf, "listen") if e not in connect]
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    _apply_secrets(conf, identity)
    return conf


def endpoint_variables(router: bool) -> tuple[str, str]:
    """The (listen, connect) override variables of a router or of any other process."""
    return (ENV_ROUTER_LISTEN, ENV_ROUTER_CONNECT) if router else (ENV_LISTEN, ENV_CONNECT)


def _apply_endpoints(conf: zenoh.Config, path: Path, endpoint: str | None, router: bool) -> None:
    if endpoint is not None:
        if not isinstance(endpoint, str) or not re.match(r"^[a-z]+/.+:\d+$", endpoint):
            raise ValueError(f"endpoint must look like 'tcp/127.0.0.1:7447', got {endpoint!r}")
        ephemeral = endpoint.rsplit(":", 1)[0] + ":0"
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", json.dumps([endpoint, ephemeral]))
    for section, env in zip(("listen", "connect"), endpoint_variables(router), strict=True):
        override = _env_endpoints(env)
        if override is not None:
            conf.insert_json5(f"{section}/endpoints", json.dumps(override))
        for e in endpoints(conf, section):
            check_endpoint(e, f"{section}/endpoints in {path}")


def _apply_secrets(conf: zenoh.Config, identity: str | None) -> None:
    """Resolve the file's secret paths in the cell folder and add this identity's
    credentials."""
    folder = cell_dir()
    for key in _SECRET_FILES:
        value = json.loads(conf.get_json(key))
        if isinstance(value, str) and value:
            full = Path(value) if Path(value).is_absolute() else folder / value
            if not full.is_file():
                raise ConfigError(f"{key}: {full} does not exist (set {ENV_CELL_DIR} to this "
                                  "host's cell folder; deploy/make-cell.sh makes one for a test)")
            conf.insert_json5(key, json.dumps(str(full.resolve())))
    found = credentials(identity)
    if found is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(found[0]))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(found[1]))


def credentials(identity: str | None) -> tuple[str, str] | None:
    """(user, password) from ``$RSDS_ZENOH_USER``/``$RSDS_ZENOH_PASSWORD``, else from
    ``$RSDS_CELL_DIR/credentials/<identity>``, else None (no authentication)."""
    user, password = os.environ.get(ENV_USER), os.environ.get(ENV_PASSWORD)
    if user or password:
        if not (user and password):
            raise ConfigError(f"set both {ENV_USER} and {ENV_PASSWORD}, or neither")
        return user, password
    if identity is None:
        return None
    path = cell_dir() / "credentials" / identity
    if not path.is_file():
        return None
    user, sep, password = path.read_text().strip().partition(":")
    if not sep or not user or not password:
        raise ConfigError(f"credentials file {path} must hold one line 'user:password'")
    return user, password


def credentials_source(identity: str | None) -> str:
    """Where :func:`credentials` looks, for messages."""
    if os.environ.get(ENV_USER):
        return f"${ENV_USER}/${ENV_PASSWORD}"
    where = cell_dir() / "credentials" / (identity or "<identity>")
    return f"{where} (or ${ENV_USER}/${ENV_PASSWORD})"


def endpoints(conf: zenoh.Config, section: str) -> list[str]:
    """The endpoints of ``section`` (``listen`` or ``connect``) for this config's mode."""
    value = json.loads(conf.get_json(f"{section}/endpoints"))
    if isinstance(value, dict):  # per-mode form {router: [...], peer: [...]}
        value = value.get(mode(conf), [])
    return [str(e) for e in value]


def mode(conf: zenoh.Config) -> str:
    return json.loads(conf.get_json("mode")) or "peer"


def write_config(path: str | os.PathLike, port: int, host: str = "127.0.0.1") -> Path:
    """Write a copy of the default config on another port (tests, several stacks on one host)."""
    text = DEFAULT_CONFIG.read_text().replace("tcp/127.0.0.1:7447", f"tcp/{host}:{int(port)}")
    text = text.replace("tcp/127.0.0.1:0", f"tcp/{host}:0")
    path = Path(path)
    path.write_text(text)
    return path
