"""Telemetry of the services: cheap meters on the hot paths, one frame a second on Zenoh.

The 1 kHz paths (a velocity query in the skill server, a tick and an answer in the simulator)
only bump integers and write one float into a preallocated ring (`Window.record`): no
allocation of ours, no lock, no Zenoh call. A publisher thread of its own, once a second,
turns the deltas into rates and the ring's new samples into percentiles and puts the frame
(protocol/telemetry.py). Counters are written by one thread and read by the publisher; under
the GIL a reader sees a value a moment old, which a once-a-second figure tolerates.

``RSDS_TELEMETRY=0`` turns it off: no meters, no publisher (bench/bench_telemetry.py compares).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from protocol import encode
from protocol.telemetry import PERIOD_S, percentiles_ms, telemetry_enabled
from services.runtime import Service

log = logging.getLogger("rsds.telemetry")

WINDOW = 4096  # samples a ring keeps: a 1 kHz stream's second, with room for bursts
MAX_SKILL_METERS = 256  # a meter per hosted skill name; more names share none (bounded memory)

__all__ = ["LoopMeter", "SkillMeters", "TelemetryPublisher", "Window", "start_publisher",
           "telemetry_enabled"]


class Window:
    """The samples recorded since the last `take`, in a fixed ring (the newest WINDOW win)."""

    __slots__ = ("_ring", "count", "_taken")

    def __init__(self, size: int = WINDOW):
        self._ring = [0.0] * size
        self.count = 0  # samples ever recorded
        self._taken = 0

    def record(self, value: float) -> None:
        ring = self._ring
        ring[self.count % len(ring)] = value
        self.count += 1

    def take(self) -> list[float]:
        """The samples recorded since the previous call (publisher thread)."""
        count, size = self.count, len(self._ring)
        new = min(count - self._taken, size)
        self._taken = count
        start = (count - new) % size
        end = start + new
        if end <= size:
            return self._ring[start:end]
        return self._ring[start:] + self._ring[:end - size]


class _Delta:
    """Per-period differences of ever-growing counters."""

    def __init__(self):
        self._last: dict = {}

    def __call__(self, key, value: int) -> int:
        previous = self._last.get(key, 0)
        self._last[key] = value
        return value - previous


class SkillMeter:
    """One skill's velocity queries: counts, compute and round-trip samples, errors by code."""

    __slots__ = ("queries", "states", "compute", "round_trip", "errors")

    def __init__(self):
        self.queries = 0
        self.states = 0
        self.compute = Window()
        self.round_trip = Window()
        self.errors: dict[str, int] = {}

    def record(self, states: int, compute_s: float, round_trip_s: float) -> None:
        self.queries += 1
        self.states += states
        self.compute.record(compute_s)
        self.round_trip.record(round_trip_s)

    def error(self, code: str) -> None:
        self.errors[code] = self.errors.get(code, 0) + 1


class SkillMeters:
    """The skill server's meters: one `SkillMeter` a skill name, and the errors of queries that
    name no hosted skill (a hostile name never makes a meter)."""

    def __init__(self):
        self._skills: dict[str, SkillMeter] = {}
        self.unrouted: dict[str, int] = {}
        self._delta = _Delta()

    def skill(self, name: str) -> SkillMeter:
        meter = self._skills.get(name)
        if meter is None:
            meter = SkillMeter()
            if len(self._skills) < MAX_SKILL_METERS:
                self._skills[name] = meter
        return meter

    def error(self, name: str | None, code: str) -> None:
        if name is None:
            self.unrouted[code] = self.unrouted.get(code, 0) + 1
        else:
            self.skill(name).error(code)

    def frame(self, hosted: dict[str, int], period_s: float) -> dict:
        """The skill server's fields: ``hosted`` maps each hosted skill to its model version."""
        skills = {}
        for name, version in sorted(hosted.items()):
            m = self.skill(name)
            skills[name] = {
                "model_version": version,
                "queries_per_s": self._delta((name, "q"), m.queries) / period_s,
                "states_per_s": self._delta((name, "s"), m.states) / period_s,
                "compute_ms": percentiles_ms(m.compute.take()),
                "round_trip_ms": percentiles_ms(m.round_trip.take()),
                "errors": dict(m.errors),
            }
        return {"skills": skills, "errors": dict(self.unrouted)}


class LoopMeter:
    """The simulator's control loop: ticks, velocity answers (latency, stale), lost queries."""

    def __init__(self):
        self.ticks = 0
        self.answers = 0
        self.stale = 0  # answers that came after a newer query had been sent
        self.lost = 0  # queries that ended without an answer (timeout, no server)
        self.latency = Window()
        self._delta = _Delta()

    def answer(self, latency_s: float, stale: bool) -> None:
        self.answers += 1
        self.stale += stale
        self.latency.record(latency_s)

    def frame(self, overruns: int, period_s: float) -> dict:
        """The loop's fields; ``overruns``: the pacer's count so far."""
        return {
            "tick_rate_hz": self._delta("ticks", self.ticks) / period_s,
            "overruns": self._delta("overruns", overruns),
            "overruns_total": overruns,
            "answer_latency_ms": percentiles_ms(self.latency.take()),
            "answers_per_s": self._delta("answers", self.answers) / period_s,
            "stale_answers": self._delta("stale", self.stale),
            "lost_queries": self._delta("lost", self.lost),
        }


class TelemetryPublisher:
    """A thread that puts ``build(period_s)`` as the service's frame every ``period_s``.

    ``build`` runs on this thread, never on a Zenoh one; an exception in it is logged and the
    next second tries again."""

    def __init__(self, service: Service, build: Callable[[float], dict], *,
                 period_s: float = PERIOD_S):
        self._service = service
        self._build = build
        self.period_s = period_s
        self._key = service.keys.telemetry(service.name, service.instance)
        self._publisher = service.session.declare_publisher(self._key)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.period_s):
            now = time.monotonic()
            period, last = max(now - last, 1e-3), now
            try:
                fields = self._build(period)
                self._publisher.put(encode({
                    "service": self._service.name, "instance": self._service.instance,
                    "time": time.time(), "period_s": period, **fields}))
            except Exception:  # a figure must never take the service down
                log.warning("telemetry frame failed", exc_info=True)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        try:
            self._publisher.undeclare()
        except Exception:
            log.debug("telemetry publisher undeclare failed", exc_info=True)


def start_publisher(service: Service, build: Callable[[float], dict]) -> TelemetryPublisher | None:
    """Start the service's telemetry (closed with the service), or None when it is off."""
    if not telemetry_enabled():
        return None
    publisher = TelemetryPublisher(service, build)
    service.on_close(publisher.close)
    return publisher
