"""Zenoh session configuration: one json5 file, overridable by ``RSDS_ZENOH_CONFIG``."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import zenoh

from protocol.keys import DEFAULT_PREFIX

ENV_CONFIG = "RSDS_ZENOH_CONFIG"
ENV_PREFIX = "RSDS_PREFIX"
DEFAULT_CONFIG = Path(__file__).with_name("zenoh.json5")


def config_path() -> Path:
    """The config file in force: ``$RSDS_ZENOH_CONFIG`` if set, else the packaged default."""
    path = os.environ.get(ENV_CONFIG)
    return Path(path) if path else DEFAULT_CONFIG


def key_prefix() -> str:
    """The key prefix in force: ``$RSDS_PREFIX`` if set, else ``DEFAULT_PREFIX``."""
    return os.environ.get(ENV_PREFIX, DEFAULT_PREFIX)


def zenoh_config(*, role: str = "service", endpoint: str | None = None,
                 path: str | os.PathLike | None = None) -> zenoh.Config:
    """Build the session config.

    role: ``"service"`` listens and connects (see zenoh.json5); ``"client"`` only connects.
    endpoint: replaces every endpoint of the file, e.g. ``"tcp/127.0.0.1:7500"``.
    """
    if role not in ("service", "client"):
        raise ValueError(f"role must be 'service' or 'client', got {role!r}")
    path = Path(path) if path is not None else config_path()
    if not path.is_file():
        raise FileNotFoundError(f"Zenoh config {path} does not exist "
                                f"(set {ENV_CONFIG} to a json5 file)")
    conf = zenoh.Config.from_file(str(path))
    if endpoint is not None:
        if not isinstance(endpoint, str) or not re.match(r"^[a-z]+/.+:\d+$", endpoint):
            raise ValueError(f"endpoint must look like 'tcp/127.0.0.1:7447', got {endpoint!r}")
        ephemeral = endpoint.rsplit(":", 1)[0] + ":0"
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", json.dumps([endpoint, ephemeral]))
    if role == "client":
        connect = set(_endpoints(conf, "connect"))
        listen = [e for e in _endpoints(conf, "listen") if e not in connect]
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


def _endpoints(conf: zenoh.Config, section: str) -> list[str]:
    value = json.loads(conf.get_json(f"{section}/endpoints"))
    if isinstance(value, dict):  # per-mode form {router: [...], peer: [...]}
        value = value.get("peer", [])
    return [str(e) for e in value]


def write_config(path: str | os.PathLike, port: int, host: str = "127.0.0.1") -> Path:
    """Write a copy of the default config on another port (tests, several stacks on one host)."""
    text = DEFAULT_CONFIG.read_text().replace("tcp/127.0.0.1:7447", f"tcp/{host}:{int(port)}")
    text = text.replace("tcp/127.0.0.1:0", f"tcp/{host}:0")
    path = Path(path)
    path.write_text(text)
    return path
