"""A cell for tests: secrets made by deploy/make-cell.sh, routers run by `rsds serve router`,
services in client mode behind them (deploy/service.json5), each process with the environment
of its host and identity. Every process started is stopped by ``close``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import zenoh

from services.launcher import free_port
from tests.conftest import REPO, Processes

SERVICE_CONFIG = REPO / "deploy/service.json5"
MULTI_HOST_ROUTER = REPO / "deploy/multi-host/router.json5"
# The rules of deploy/access_control.json5 are written for the default prefix.
PREFIX = "rsds"
_CELL_VARS = ("RSDS_ZENOH_LISTEN", "RSDS_ZENOH_CONNECT", "RSDS_ROUTER_LISTEN",
              "RSDS_ROUTER_CONNECT", "RSDS_ZENOH_USER", "RSDS_ZENOH_PASSWORD",
              "RSDS_CELL_DIR", "RSDS_ROUTER_CONFIG", "RSDS_ACCESS_CONTROL", "RSDS_ZENOH_CONFIG")


def make_cell(folder: Path, *hosts: str) -> Path:
    """Run deploy/make-cell.sh: ``folder`` for one host, ``folder/NAME`` for ``NAME=ADDRESS``."""
    subprocess.run([str(REPO / "deploy/make-cell.sh"), str(folder), *hosts], check=True,
                   capture_output=True, timeout=60)
    return folder


def base_env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _CELL_VARS}
    env.update(PYTHONPATH=str(REPO), RSDS_PREFIX=PREFIX, RSDS_LOG_LEVEL="DEBUG",
               RSDS_MODELS=str(tmp / "models"), PYTHONUNBUFFERED="1")
    return env


def router_env(base: dict, cell_dir: Path, listen: list[str], connect: list[str] = (),
               config: Path | None = None) -> dict[str, str]:
    env = dict(base, RSDS_CELL_DIR=str(cell_dir), RSDS_ROUTER_LISTEN=",".join(listen),
               RSDS_ROUTER_CONNECT=",".join(connect))
    if config is not None:
        env["RSDS_ROUTER_CONFIG"] = str(config)
    return env


def host_env(base: dict, cell_dir: Path, router_port: int) -> dict[str, str]:
    """The environment of a host's processes: client mode to the router on loopback."""
    return dict(base, RSDS_CELL_DIR=str(cell_dir), RSDS_ZENOH_CONFIG=str(SERVICE_CONFIG),
                RSDS_ZENOH_CONNECT=f"tcp/127.0.0.1:{router_port}")


def raw_session(port: int, *, cell_dir: Path | None = None, identity: str | None = None,
                mode: str = "client", host: str = "127.0.0.1") -> zenoh.Session:
    """A bare Zenoh session (not our client library) to a router, with an identity's
    credentials or none."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/{host}:{port}"]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    if identity is not None:
        user, password = (cell_dir / "credentials" / identity).read_text().strip().split(":")
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(conf)


class OneHostCell:
    """A router on a free loopback port and the services started behind it."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.dir = make_cell(tmp / "cell")
        self.base = base_env(tmp)
        self.port = free_port()
        self.procs = Processes(self.base, tmp)

    def start_router(self):
        self.procs.env = router_env(self.base, self.dir, [f"tcp/127.0.0.1:{self.port}"])
        return self.procs.start("serve", "router", name="router")

    def start(self, *args: str, name: str):
        self.procs.env = self.env()
        return self.procs.start(*args, name=name)

    def env(self) -> dict[str, str]:
        return host_env(self.base, self.dir, self.port)

    def client(self, timeout: float = 5.0):
        """A SkillClient of the cell's client identity (made in a subprocess-free way: the
        environment is this process's, set for the call)."""
        from clients import SkillClient

        saved = {k: os.environ.get(k) for k in self.env()}
        os.environ.update(self.env())
        try:
            return SkillClient(timeout=timeout)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def close(self):
        self.procs.stop_all()


def rsds(env: dict, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "apps.cli", *args], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)
