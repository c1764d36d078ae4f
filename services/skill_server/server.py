"""The skill server process.

Queryables (see docs/protocol.md):
  <prefix>/skills                 -> the hosted skills
  <prefix>/skill/<name>/velocity  {x: (N, n)} -> {xdot: (N, n), model_version}
  <prefix>/skill/<name>/info      -> manifold, attractor, version, metadata, demos (a count)
  <prefix>/skill/<name>/demos     -> the demonstrations, where known (demos.py)
Subscriber:
  <prefix>/model/<name>           a whole .rsds file; validated, then swapped in between queries
Fetches:
  <prefix>/store/*                the newest stored model of each skill, from every trainer (model
                                  store) at start and whenever a trainer appears

Velocity queries have a worker thread of their own, so a slow info or model load never delays
the control loop's query; inference never runs on a Zenoh thread.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np
import torch
import zenoh

import models
from protocol import ErrorCode, ProtocolError, decode, decode_array, encode_array
from protocol.keys import check_name
from realtime import normal_priority, set_realtime_priority
from services.runtime import (
    QueryWorker,
    Service,
    add_realtime_argument,
    error_of,
    finish,
    payload_of,
    running,
    setup_logging,
)
from services.skill_server.demos import Demonstrations
from services.skill_server.registry import SkillRegistry, builtin_skills, name_and_version
from services.telemetry import SkillMeters, start_publisher, telemetry_enabled

log = logging.getLogger("rsds.skill_server")

SERVICE = "skill_server"
SHIPPED = Path(__file__).resolve().parents[2] / "skills" / "shipped"  # trained skills in the repo
STORE_SERVICES = ("trainer",)  # services whose appearance means a model store to fetch from
FETCH_TIMEOUT = 10.0  # s
# A service's token comes up a moment before its queryables: fetch at once and again after these.
FETCH_RETRIES = (1.0, 3.0, 10.0)  # s
_FETCH = "fetch"  # a loader-queue item: ask the model stores


class SkillServer:
    """Serves the skills of a registry over one service session."""

    def __init__(self, service: Service, registry: SkillRegistry):
        self.service = service
        self.registry = registry
        keys = service.keys
        self._models: queue.Queue[tuple[str, object] | None] = queue.Queue(maxsize=16)
        self.meters = SkillMeters() if telemetry_enabled() else None  # services/telemetry.py
        self._velocity_worker = _VelocityWorker(self, service.session, keys.velocity_any())
        service.on_close(self._velocity_worker.close)
        self._demos = Demonstrations()
        service.serve(keys.info_any(), self._info)
        service.serve(keys.demos_any(), lambda q: self._demos.reply(self._skill_of(q)))
        service.serve(keys.skills(), self._skills)
        self._sub = service.session.declare_subscriber(keys.model_any(), self._on_model)
        service.on_close(self._sub.undeclare)
        self._loader = threading.Thread(target=self._load_models, name="model-loader", daemon=True)
        self._loader.start()
        service.on_close(self._stop_loader)
        # A trainer's token (history included) triggers a fetch of the skills we lack or have older.
        liveliness = service.session.liveliness()
        self._stores = [liveliness.declare_subscriber(keys.alive_any(s), self._on_store,
                                                      history=True) for s in STORE_SERVICES]
        for sub in self._stores:
            service.on_close(sub.undeclare)
        if self.meters is not None:
            start_publisher(service, self._telemetry)

    def _telemetry(self, period_s: float) -> dict:
        hosted = {s.name: s.version for s in self.registry.all()}
        return self.meters.frame(hosted, period_s)

    # -- queries -------------------------------------------------------------------------
    def parse_velocity(self, query: zenoh.Query):
        """(hosted skill, decoded states) of a velocity query, or ProtocolError; the states
        are not checked yet (``HostedSkill.reply`` or ``check_states`` does that)."""
        key = str(query.key_expr)
        skill = self.registry.get(self.service.keys.name_at(key, 1))
        payload = payload_of(query, key)
        head = skill.request_head
        if len(payload) == len(head) + 8 * skill.ambient_dim and payload.startswith(head):
            # one float64 state as the protocol encodes it (clients, the simulator at 1 kHz)
            return skill, np.frombuffer(payload, np.float64, offset=len(head)).reshape(1, -1)
        msg = decode(payload, required=("x",))
        return skill, decode_array(msg["x"], "x")

    def _skill_of(self, query: zenoh.Query):
        return self.registry.get(self.service.keys.name_at(str(query.key_expr), 1))

    def _info(self, query: zenoh.Query) -> dict:
        skill = self._skill_of(query)
        info = skill.info()
        info["attractor"] = encode_array(info["attractor"])
        info["demos"] = len(self._demos.of(skill))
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

    def _on_store(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            source = str(sample.key_expr)
            self._request_fetch(source)
            for delay in FETCH_RETRIES:
                timer = threading.Timer(delay, self._request_fetch, (source,))
                timer.daemon = True
                timer.start()

    def _request_fetch(self, source: str) -> None:
        try:
            self._models.put_nowait((_FETCH, source))
        except queue.Full:
            log.warning("not fetching models for %s: loader queue full", source)

    def _load_models(self) -> None:
        normal_priority()  # loading and compiling must never delay a real-time velocity query
        while True:
            item = self._models.get()
            if item is None:
                return
            key, data = item
            try:
                if key == _FETCH:
                    self.fetch_models(source=str(data))
                else:
                    self.accept_model(self.service.keys.name_at(key, 1), data,
                                      source=f"zenoh:{key}")
            except Exception:  # the loader must outlive any publication
                log.exception("model loader failed on %s", key)

    def fetch_models(self, source: str = "", timeout: float = FETCH_TIMEOUT) -> int:
        """Ask the model stores for the newest model of every skill; host those newer than ours."""
        replies = self.service.session.get(self.service.keys.model_fetch_any(),
                                           target=zenoh.QueryTarget.ALL, timeout=timeout)
        swapped = 0
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                msg = decode(reply.ok.payload.to_bytes(), required=("skill", "version", "model"))
                name = check_name("skill", msg["skill"])
                version, data = msg["version"], msg["model"]
                if not isinstance(data, bytes) or not isinstance(version, int):
                    raise ValueError("model must be bytes and version an integer")
            except (ValueError, ProtocolError) as exc:
                log.warning("unreadable store reply on %s: %s", reply.ok.key_expr, exc)
                continue
            hosted = self.registry.version(name)
            if hosted is not None and hosted >= version:
                continue  # nothing newer: do not decode it again
            swapped += self.accept_model(name, data, source=f"store:{msg.get('trainer', source)}")
        if swapped:
            log.info("fetched %d model(s) from the model stores (%s)", swapped, source)
        return swapped

    def accept_model(self, name: str, data: bytes, source: str) -> bool:
        """Validate a published model file and swap it in if newer; refusals are logged.

        models.model_from_bytes is the validation: msgpack only (a pickle is refused unread),
        exact keys, shapes, dtypes, finite values, attractor on the manifold, finite velocities."""
        try:
            model = models.model_from_bytes(data)
            file_name, version = name_and_version(Path(f"{name}.rsds"), model)
        except Exception as exc:  # a hostile payload may raise anything; the loader goes on
            log.warning("refused model for %s from %s: %s", name, source, exc)
            return False
        if file_name != name:
            log.warning("refused model from %s: it is for skill %r, published as %r", source,
                        file_name, name)
            return False
        return self.registry.offer(name, model, version, source)

    def _stop_loader(self) -> None:
        self._models.put(None)
        self._loader.join(2.0)


MAX_COALESCE = 64  # queries answered by one model call when they queue up


class _VelocityWorker(QueryWorker):
    """The velocity queryable, drained by its own thread.

    Queries that queued up while the model was busy (several robots, a slow model, a loaded
    machine) are answered together: one model call per skill over all their states, then one
    reply each. A lone query goes straight through, so nothing is added to the usual path.
    """

    def __init__(self, server: "SkillServer", session: zenoh.Session, key: str):
        self._server = server
        self._meters = server.meters  # None: telemetry off
        super().__init__(session, key, None, name="velocity")

    def _run(self) -> None:
        while True:
            try:
                queries = [self._channel.recv()]
                while len(queries) < MAX_COALESCE:
                    query = self._channel.try_recv()
                    if query is None:
                        break
                    queries.append(query)
            except zenoh.ZError:  # the queryable was undeclared
                return
            try:
                self._answer(queries)
            except Exception:  # a bug here must not stop every later velocity query
                log.exception("velocity worker: answering %d queries failed", len(queries))

    def _answer(self, queries: list) -> None:
        received = time.perf_counter()  # the round trip as the server sees it starts here
        groups: dict[int, tuple] = {}  # id(hosted skill) -> (skill, [(query, decoded states)])
        for query in queries:
            try:
                skill, x = self._server.parse_velocity(query)
            except Exception as exc:  # a bad request or a bug must not kill the worker
                self._fail(None, query, exc)
                continue
            groups.setdefault(id(skill), (skill, []))[1].append((query, x))
        for skill, items in groups.values():
            if len(items) == 1:  # the usual case, one robot's query at a time: the hot path
                query, x = items[0]
                start = time.perf_counter()
                try:
                    payload = skill.reply(x)
                except Exception as exc:
                    self._fail(skill.name, query, exc)
                    continue
                computed = time.perf_counter()
                finish(query, payload=payload)
                if self._meters is not None:
                    self._meters.skill(skill.name).record(
                        x.shape[0] if x.ndim == 2 else 1, computed - start,
                        time.perf_counter() - received)
            else:
                self._answer_together(skill, items, received)

    def _fail(self, skill: str | None, query, exc: Exception) -> None:
        error = error_of(exc, query)
        key = str(query.key_expr)  # read before finish: a dropped query's key raises ZError
        finish(query, error=error)
        if self._meters is not None:
            if skill is None:  # counted under the skill only if the key names a hosted one
                name = self._server.service.keys.name_at(key, 1)
                skill = name if self._server.registry.version(name) is not None else None
            self._meters.error(skill, ErrorCode(error[0]).value)

    def _answer_together(self, skill, items: list, received: float) -> None:
        """Queries for one skill that queued up: one model call over all their states. When
        every query holds float64 states of the skill's width (a pipelined simulator's, a few
        robots'), they go through the hot path together, its compiled check included; if that
        refuses any row, or otherwise, each query is checked on its own, so that one bad query
        fails alone, with its own reason."""
        n = skill.ambient_dim
        if all(x.dtype == np.float64 and x.ndim == 2 and x.shape[1] == n for _, x in items):
            started = time.perf_counter()
            try:
                xdot = skill.served_velocity(np.concatenate([x for _, x in items]))
            except Exception:  # a refused row, or an error that the checks below will name
                pass
            else:
                self._reply_together(skill, items, xdot, started, received)
                return
        checked = []
        for query, x in items:
            try:
                checked.append((query, skill.check_states(x)))
            except Exception as exc:
                self._fail(skill.name, query, exc)
        if not checked:
            return
        started = time.perf_counter()
        try:
            xdot = skill.velocity(np.concatenate([x for _, x in checked]))
        except Exception as exc:
            for query, _ in checked:
                self._fail(skill.name, query, exc)
            return
        self._reply_together(skill, checked, xdot, started, received)

    def _reply_together(self, skill, items: list, xdot: np.ndarray, started: float,
                        received: float) -> None:
        """One reply each, from the velocities ``xdot`` of all the items' states in order."""
        compute = (time.perf_counter() - started) / len(items)  # the call's share of each
        start = 0
        for query, x in items:
            finish(query, payload=skill.encode_reply(xdot[start:start + len(x)]))
            start += len(x)
            if self._meters is not None:
                self._meters.skill(skill.name).record(len(x), compute,
                                                      time.perf_counter() - received)

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds serve skill-server",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--models", action="append", default=None, type=Path,
                        help="model directory to load .rsds files from (repeatable; default: "
                             "$RSDS_MODELS or var/models)")
    parser.add_argument("--no-builtin", action="store_true",
                        help="do not host the built-in geodesic skill")
    parser.add_argument("--no-shipped", action="store_true",
                        help="do not host the skills shipped in skills/shipped")
    parser.add_argument("--log-level", default=os.environ.get("RSDS_LOG_LEVEL", "INFO"))
    add_realtime_argument(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    # Small per-query work: intra-op threads cost more than they save and steal the sim's core.
    torch.set_num_threads(int(os.environ.get("RSDS_TORCH_THREADS", "1")))

    registry = SkillRegistry()
    if not args.no_builtin:
        for name, model in builtin_skills().items():
            registry.offer(name, model, model.metadata["version"], "builtin")
    dirs = args.models or [Path(p) for p in os.environ.get("RSDS_MODELS", "var/models")
                           .split(os.pathsep) if p]
    if not args.no_shipped:
        dirs.append(SHIPPED)
    for directory in dirs:
        registry.load_dir(directory)

    if args.realtime_priority:  # before the session opens: Zenoh's threads inherit it
        set_realtime_priority(args.realtime_priority)
    with running(Service(SERVICE)) as service:
        SkillServer(service, registry)
        log.info("hosting %s", ", ".join(registry.names()) or "no skills")
        service.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
