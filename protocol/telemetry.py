"""Telemetry frames: what each service publishes once a second on
``<prefix>/telemetry/<service>/<instance>`` (docs/protocol.md §Telemetry).

A frame is a msgpack map with the schema version, like every message, and these fields:

    service, instance   str: who publishes it (the liveliness token's chunks)
    time                float: Unix time of the frame, s
    period_s            float: the span the rates and percentiles cover, s

then the service's own (``SKILL_SERVER_FIELDS``, ``SIM_FIELDS``, ``TRAINER_FIELDS``). A
percentile pair is ``{"p50": ms, "p99": ms, "n": samples}`` (``p50``/``p99`` None without
samples). Frames are figures for people and dashboards, never a control input: a reader
takes what it knows and ignores the rest, so a service may add fields without a new version.
"""

from __future__ import annotations

import math
import os

from protocol.errors import ErrorCode, ProtocolError
from protocol.messages import decode

PERIOD_S = 1.0  # s between two frames of one service
ENV_TELEMETRY = "RSDS_TELEMETRY"  # "0", "off" or "false": a service publishes no telemetry

COMMON_FIELDS = ("service", "instance", "time", "period_s")
# skills: {name: {model_version, queries_per_s, states_per_s, compute_ms, round_trip_ms,
#                 errors: {code: count}}}; errors: {code: count} of queries naming no hosted skill
SKILL_SERVER_FIELDS = ("skills", "errors")
# tick_rate_hz, overruns (in the period), answer_latency_ms, answers_per_s, stale_answers,
# lost_queries (in the period), execution: None or {goal_id, skill, status, position_error,
# orientation_error, model_version}
SIM_FIELDS = ("robot", "tick_rate_hz", "overruns", "answer_latency_ms", "answers_per_s",
              "stale_answers", "lost_queries", "execution")
# queued: [{job, skill}], running: [{job, skill, epoch, epochs, loss, eta_s}], queue_size
TRAINER_FIELDS = ("queued", "running", "queue_size")
FIELDS = {"skill_server": SKILL_SERVER_FIELDS, "sim": SIM_FIELDS, "trainer": TRAINER_FIELDS}


def telemetry_enabled(environ=None) -> bool:
    """False when ``$RSDS_TELEMETRY`` turns telemetry off (the benchmark's other side)."""
    value = (environ if environ is not None else os.environ).get(ENV_TELEMETRY, "1")
    return value.strip().lower() not in ("0", "off", "false", "no")


def percentiles_ms(values) -> dict:
    """``{"p50", "p99", "n"}`` in ms of durations in s (a sequence or numpy array)."""
    n = len(values)
    if n == 0:
        return {"p50": None, "p99": None, "n": 0}
    ordered = sorted(values)
    return {"p50": _rank(ordered, 0.50) * 1e3, "p99": _rank(ordered, 0.99) * 1e3, "n": n}


def _rank(ordered: list, q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default percentile)."""
    pos = q * (len(ordered) - 1)
    low = math.floor(pos)
    high = min(low + 1, len(ordered) - 1)
    return float(ordered[low] + (ordered[high] - ordered[low]) * (pos - low))


def parse_frame(payload: bytes) -> dict:
    """A telemetry frame, checked: the common fields with their types, and for a known service
    its fields present; ProtocolError(MALFORMED) names what is wrong."""
    msg = decode(payload, required=COMMON_FIELDS)
    for name in ("service", "instance"):
        if not isinstance(msg[name], str):
            raise ProtocolError(ErrorCode.MALFORMED, f"{name} must be a string")
    for name in ("time", "period_s"):
        if isinstance(msg[name], bool) or not isinstance(msg[name], (int, float)):
            raise ProtocolError(ErrorCode.MALFORMED, f"{name} must be a number")
    missing = [f for f in FIELDS.get(msg["service"], ()) if f not in msg]
    if missing:
        raise ProtocolError(ErrorCode.MALFORMED,
                            f"{msg['service']} frame lacks field(s): {', '.join(missing)}")
    return msg
