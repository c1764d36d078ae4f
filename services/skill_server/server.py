"""The skill server process.

Queryables (see docs/protocol.md):
  <prefix>/skills                 -> the hosted skills
  <prefix>/skill/<name>/velocity  {x: (N, n)} -> {xdot: (N, n), model_version}
  <prefix>/skill/<name>/info      -> manifold, attractor, version, metadata
Subscriber:
  <prefix>/model/<name>           a whole .rsds file; validated, then swapped in between queries

Velocity queries have a worker thread of their own, so a slow info or model load never delays
the control loop's query; inference never runs on a Zenoh thread.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import threading
from pathlib import Path

import torch
import zenoh

import models
from services.protocol import ErrorCode, ProtocolError, decode, decode_array, encode_array
from services.runtime import Service, payload_of, running, setup_logging
from services.skill_server.registry import SkillRegistry, _name_and_version, builtin_skills

log = logging.getLogger("rsds.skill_server")

SERVICE = "skill_server"


class SkillServer:
    """Serves the skills of a registry over one service session."""

    def __init__(self, service: Service, registry: SkillRegistry):
        self.service = service
        self.registry = registry
        keys = service.keys
        self._models: queue.Queue[tuple[str, bytes] | None] = queue.Queue(maxsize=16)
        service.serve(keys.velocity_any(), self._velocity)
        service.serve(keys.info_any(), self._info)
        service.serve(keys.skills(), self._skills)
        self._sub = service.session.declare_subscriber(keys.model_any(), self._on_model)
        service.on_close(self._sub.undeclare)
        self._loader = threading.Thread(target=self._load_models, name="model-loader", daemon=True)
        self._loader.start()
        service.on_close(self._stop_loader)

    # -- queries -------------------------------------------------------------------------
    def _velocity(self, query: zenoh.Query) -> dict:
        skill = self.registry.get(self.service.keys.name_at(str(query.key_expr), 1))
        msg = decode(payload_of(query), required=("x",))
        x = skill.check_states(decode_array(msg["x"], "x"))
        xdot = skill.velocity(x)
        return {"skill": skill.name, "xdot": encode_array(xdot), "model_version": skill.version}

    def _info(self, query: zenoh.Query) -> dict:
        skill = self.registry.get(self.service.keys.name_at(str(query.key_expr), 1))
        info = skill.info()
        info["attractor"] = encode_array(info["attractor"])
        info["server"] = self.service.instance
        return info

    def _skills(self, query: zenoh.Query) -> dict:
        return {
            "server": self.service.instance,
            "skills": [
                {"name": s.name, "model_version": s.version, "manifold": str(s.model.manifold),
                 "ambient_dim": s.ambient_dim}
                for s in self.registry.all()
            ],
        }

    # -- model publications -------------------------------------------------------------
    def _on_model(self, sample: zenoh.Sample) -> None:
        # Zenoh thread: only hand the bytes over; validation and loading happen in our thread.
        try:
            self._models.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            log.warning("dropping model publication on %s: loader queue full", sample.key_expr)

    def _load_models(self) -> None:
        while True:
            item = self._models.get()
            if item is None:
                return
            key, data = item
            self.accept_model(self.service.keys.name_at(key, 1), data, source=f"zenoh:{key}")

    def accept_model(self, name: str, data: bytes, source: str) -> bool:
        """Validate a published model file and swap it in if newer; refusals are logged."""
        try:
            model = models.model_from_bytes(data)
            file_name, version = _name_and_version(Path(f"{name}.rsds"), model)
        except (ValueError, ProtocolError) as exc:
            log.warning("refused model for %s from %s: %s", name, source, exc)
            return False
        if file_name != name:
            log.warning("refused model from %s: it is for skill %r, published as %r", source, file_name, name)
            return False
        return self.registry.offer(name, model, version, source)

    def _stop_loader(self) -> None:
        self._models.put(None)
        self._loader.join(2.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds serve skill-server", description=__doc__.splitlines()[0])
    parser.add_argument("--models", action="append", default=None, type=Path,
                        help="model directory to load .rsds files from (repeatable; default: $RSDS_MODELS or var/models)")
    parser.add_argument("--no-builtin", action="store_true", help="do not host the built-in geodesic skill")
    parser.add_argument("--log-level", default=os.environ.get("RSDS_LOG_LEVEL", "INFO"))
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    # Small per-query work: intra-op threads cost more than they save and steal the sim's core.
    torch.set_num_threads(int(os.environ.get("RSDS_TORCH_THREADS", "1")))

    registry = SkillRegistry()
    if not args.no_builtin:
        for name, model in builtin_skills().items():
            registry.offer(name, model, model.metadata["version"], "builtin")
    dirs = args.models or [Path(p) for p in os.environ.get("RSDS_MODELS", "var/models").split(os.pathsep)]
    for directory in dirs:
        registry.load_dir(directory)

    with running(Service(SERVICE)) as service:
        SkillServer(service, registry)
        log.info("hosting %s", ", ".join(registry.names()) or "no skills")
        service.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
