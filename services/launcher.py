"""``rsds up``: the services of compose.yaml as local processes under supervisor.

compose.yaml is the one description of the stack. Locally each service's ``command`` runs in
this Python environment (a leading ``rsds`` becomes ``python -m apps.cli``), with its
``environment``, under a generated supervisord config that restarts crashed services and keeps
one log per service in ``var/log/``. Start order does not matter: the services wait for their
peers through Zenoh liveliness. As in Compose, a service with ``profiles`` (the cell's
``router``) starts only when named: ``rsds up`` alone is the single-host stack.
"""

from __future__ import annotations

import os
import shlex
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from dataclasses import dataclass
from http.client import HTTPConnection
from pathlib import Path

import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_COMPOSE = REPO_ROOT / "compose.yaml"

# compose restart policy -> supervisor autorestart
_RESTART = {"no": "false", "always": "true", "unless-stopped": "true", "on-failure": "unexpected"}


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    command: list[str]
    environment: dict[str, str]
    restart: str
    profiles: tuple[str, ...] = ()


class LauncherError(RuntimeError):
    pass


def load_compose(path: Path = DEFAULT_COMPOSE) -> dict[str, ServiceSpec]:
    """The services of a compose file, validated enough to run them."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise LauncherError(f"cannot read {path}: {exc}") from None
    services = (doc or {}).get("services")
    if not isinstance(services, dict) or not services:
        raise LauncherError(f"{path} has no services")
    specs = {}
    for name, body in services.items():
        command = body.get("command")
        if isinstance(command, str):
            command = shlex.split(command)
        if (not isinstance(command, list) or not command
                or not all(isinstance(c, str) for c in command)):
            raise LauncherError(f"service {name!r}: command must be a non-empty list of strings")
        env = body.get("environment") or {}
        if isinstance(env, list):  # the KEY=VALUE list form; a bare KEY passes through
            env = dict(item.split("=", 1) if "=" in item else (item, None) for item in env)
        # As in Compose, a variable without a value comes from the caller's environment: it is
        # left out here, and supervisord hands its own environment down to the service.
        env = {k: v for k, v in env.items() if v is not None}
        restart = str(body.get("restart", "no"))
        if restart.split(":")[0] not in _RESTART:
            raise LauncherError(f"service {name!r}: unknown restart policy {restart!r}")
        profiles = body.get("profiles") or []
        if not isinstance(profiles, list) or not all(isinstance(p, str) for p in profiles):
            raise LauncherError(f"service {name!r}: profiles must be a list of names")
        specs[name] = ServiceSpec(name, command, {str(k): str(v) for k, v in env.items()},
                                  restart.split(":")[0], tuple(profiles))
    return specs


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def private_env(folder: Path, *, prefix: str, log_level: str = "INFO") -> dict[str, str]:
    """The environment of a private stack (tests, benchmarks): this environment plus a Zenoh
    config on a free port of its own written under ``folder``, its own key prefix and model
    folder, and this checkout on the Python path, so that nothing of another stack on the host
    is seen."""
    from protocol.config import ENV_CONFIG, ENV_PREFIX, write_config

    folder = Path(folder)
    conf = write_config(folder / "zenoh.json5", free_port())
    return dict(os.environ, **{ENV_CONFIG: str(conf), ENV_PREFIX: prefix,
                               "PYTHONPATH": str(REPO_ROOT), "RSDS_LOG_LEVEL": log_level,
                               "RSDS_MODELS": str(folder / "models")})


class Stack:
    """The local stack rooted at ``root`` (state in ``root/var``)."""

    def __init__(self, root: Path | None = None, compose: Path = DEFAULT_COMPOSE):
        self.root = Path(root or os.environ.get("RSDS_HOME") or Path.cwd()).resolve()
        self.compose = Path(compose)
        self.var = self.root / "var"
        self.run_dir = self.var / "run"
        self.log_dir = self.var / "log"
        self.conf_path = self.run_dir / "supervisord.conf"
        self.sock = self.run_dir / "supervisor.sock"
        self.pidfile = self.run_dir / "supervisord.pid"

    # -- config ---------------------------------------------------------------------------
    def local_command(self, spec: ServiceSpec) -> list[str]:
        cmd = list(spec.command)
        if cmd[0] == "rsds":
            cmd = [sys.executable, "-m", "apps.cli", *cmd[1:]]
        return cmd

    def write_config(self, services: list[str] | None = None) -> Path:
        specs = load_compose(self.compose)
        chosen = services or [name for name, spec in specs.items() if not spec.profiles]
        unknown = [s for s in chosen if s not in specs]
        if unknown:
            raise LauncherError(f"unknown service(s) {', '.join(unknown)}; "
                                f"compose.yaml has {', '.join(specs)}")
        for d in (self.run_dir, self.log_dir, self.var / "models"):
            d.mkdir(parents=True, exist_ok=True)
        pythonpath = os.pathsep.join(
            p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p)
        lines = [
            "; generated by `rsds up` from compose.yaml; do not edit",
            "[unix_http_server]", f"file={self.sock}", "",
            "[supervisord]", f"logfile={self.log_dir / 'supervisord.log'}",
            f"pidfile={self.pidfile}",
            f"directory={self.root}", "logfile_maxbytes=10MB", "loglevel=info", "",
            "[rpcinterface:supervisor]",
            "supervisor.rpcinterface_factory = supervisor.rpcinterface:make_main_rpcinterface", "",
            "[supervisorctl]", f"serverurl=unix://{self.sock}", "",
        ]
        for name in chosen:
            spec = specs[name]
            env = {"PYTHONUNBUFFERED": "1", "PYTHONPATH": pythonpath, "MPLBACKEND": "Agg",
                   **spec.environment}
            lines += [
                f"[program:{name}]",
                "command=" + " ".join(shlex.quote(c) for c in self.local_command(spec)),
                f"directory={self.root}",
                "environment=" + ",".join(f'{k}="{_escape(v)}"' for k, v in env.items()),
                f"autorestart={_RESTART[spec.restart]}",
                "startsecs=2", "startretries=5", "stopsignal=TERM", "stopwaitsecs=10",
                "stopasgroup=true", "killasgroup=true", "redirect_stderr=true",
                f"stdout_logfile={self.log_dir / (name + '.log')}",
                "stdout_logfile_maxbytes=10MB", "",
            ]
        self.conf_path.write_text("\n".join(lines))
        return self.conf_path

    # -- supervisor ----------------------------------------------------------------------
    def _rpc(self):
        return xmlrpc.client.ServerProxy("http://localhost",
                                         transport=_UnixTransport(str(self.sock)))

    def supervisord_pid(self) -> int | None:
        try:
            pid = int(self.pidfile.read_text().strip())
        except (OSError, ValueError):
            return None
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return pid

    def is_running(self) -> bool:
        if self.supervisord_pid() is None:
            return False
        try:
            return self._rpc().supervisor.getState()["statename"] == "RUNNING"
        except (OSError, xmlrpc.client.Error):
            return False

    def processes(self) -> list[dict]:
        return self._rpc().supervisor.getAllProcessInfo()

    def up(self, *, detach: bool, services: list[str] | None = None, wait: float = 60.0) -> int:
        if self.is_running():
            raise LauncherError(f"the stack under {self.root} is already running "
                                "(rsds status; rsds down)")
        conf = self.write_config(services)
        cmd = [sys.executable, "-m", "supervisor.supervisord", "-c", str(conf)]
        if detach:
            subprocess.run(cmd, check=True, cwd=self.root)
            self.wait_running(wait)
            return 0
        proc = subprocess.Popen([*cmd, "-n"], cwd=self.root)
        # SIGTERM to us means the same as Ctrl-C: stop the whole stack.
        previous = signal.signal(signal.SIGTERM,
                                 lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
        try:
            return proc.wait()
        except KeyboardInterrupt:
            # A terminal's Ctrl-C reached supervisord too; a signal sent to us alone did not.
            # Either way one SIGTERM makes it stop every service and exit.
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            return 0
        finally:
            signal.signal(signal.SIGTERM, previous)

    def wait_running(self, timeout: float) -> None:
        """Until every program is RUNNING (past its startsecs), or raise with the laggards."""
        deadline = time.monotonic() + timeout
        states: dict[str, str] = {}
        while time.monotonic() < deadline:
            try:
                states = {p["name"]: p["statename"] for p in self.processes()}
                if states and all(s == "RUNNING" for s in states.values()):
                    return
                if any(s == "FATAL" for s in states.values()):
                    break
            except (OSError, xmlrpc.client.Error):
                pass
            time.sleep(0.2)
        raise LauncherError(f"services not running after {timeout:.0f} s: "
                            f"{states or 'supervisord not answering'}; "
                            f"see {self.log_dir}")

    def down(self, timeout: float = 30.0) -> bool:
        """Stop every service and supervisord; True if something was running."""
        pid = self.supervisord_pid()
        if pid is None:
            return False
        try:
            self._rpc().supervisor.shutdown()
        except (OSError, xmlrpc.client.Error):
            os.kill(pid, signal.SIGTERM)
        # supervisord removes its pidfile before it exits: wait for the process itself.
        deadline = time.monotonic() + timeout
        while _pid_alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        if _pid_alive(pid):
            os.kill(pid, signal.SIGKILL)
        return True

    def log_path(self, service: str) -> Path:
        if service not in load_compose(self.compose) and service != "supervisord":
            known = ", ".join(load_compose(self.compose))
            raise LauncherError(f"unknown service {service!r}; compose.yaml has {known}")
        return self.log_dir / f"{service}.log"


def _pid_alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie counts as gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("%", "%%")


class _UnixTransport(xmlrpc.client.Transport):
    """XML-RPC over supervisord's unix socket."""

    def __init__(self, path: str):
        super().__init__()
        self._path = path

    def make_connection(self, host):
        path = self._path

        class _Conn(HTTPConnection):
            def connect(self):
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self.sock.settimeout(10)
                self.sock.connect(path)

        return _Conn("localhost")
