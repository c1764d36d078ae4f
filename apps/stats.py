"""``rsds stats``: the services' telemetry, live, one line per service instance.

    rsds stats              refreshed every second until Ctrl-C
    rsds stats --once       one frame of every service that answers within --wait s, then exit

Exit status 1 when no service published telemetry within --wait s.
"""

from __future__ import annotations

import argparse
import sys
import time

from clients import SkillClient
from clients.telemetry import ServiceView, TelemetryFeed

CLEAR = "\x1b[H\x1b[J"  # cursor home, clear the screen: the live view redraws in place


def _ms(pair: dict | None) -> str:
    if not pair or pair.get("p50") is None:
        return "-"
    return f"{pair['p50']:.3f}/{pair['p99']:.3f}"


def _errors(errors: dict) -> str:
    return ",".join(f"{code}:{n}" for code, n in sorted(errors.items())) or "0"


def skill_server_line(frame: dict) -> str:
    parts = []
    for name, s in frame.get("skills", {}).items():
        parts.append(f"{name} v{s['model_version']} {s['queries_per_s']:.0f} q/s "
                     f"{s['states_per_s']:.0f} st/s compute {_ms(s['compute_ms'])} ms "
                     f"rtt {_ms(s['round_trip_ms'])} ms err {_errors(s['errors'])}")
    if frame.get("errors"):
        parts.append(f"unrouted err {_errors(frame['errors'])}")
    return " | ".join(parts) or "no skills"


def sim_line(frame: dict) -> str:
    line = (f"{frame['robot']} {frame['tick_rate_hz']:.0f} Hz overruns {frame['overruns']} "
            f"answers {frame['answers_per_s']:.0f}/s latency {_ms(frame['answer_latency_ms'])} ms "
            f"stale {frame['stale_answers']} lost {frame['lost_queries']}")
    ex = frame.get("execution")
    if ex:
        line += (f" | {ex['skill']} {ex['goal_id']} {ex['status']} "
                 f"{ex['position_error'] * 1e3:.1f} mm {ex['orientation_error']:.3f} rad")
    else:
        line += " | idle"
    return line


def trainer_line(frame: dict) -> str:
    running = ", ".join(f"{j['skill']} {j['epoch']}/{j['epochs']}" for j in frame["running"])
    return (f"queue {len(frame['queued'])}/{frame['queue_size']} running "
            f"{len(frame['running'])}" + (f": {running}" if running else ""))


LINES = {"skill_server": skill_server_line, "sim": sim_line, "trainer": trainer_line}


def line(view: ServiceView) -> str:
    """One service instance in one line: name, instance, liveness, then its own figures."""
    head = f"{view.service:<13} {view.instance:<12} "
    if not view.alive:
        return head + "GONE" + (f" (last frame {view.age_s:.0f} s ago)" if view.age_s else "")
    if not view.frame:
        return head + "alive, no telemetry yet"
    render = LINES.get(view.service)
    try:
        return head + (render(view.frame) if render else f"{len(view.frame)} fields")
    except (KeyError, TypeError, ValueError) as exc:  # a frame of another schema: say so
        return head + f"unreadable frame ({type(exc).__name__}: {exc})"


def render(feed: TelemetryFeed) -> str:
    return "\n".join(line(v) for v in feed.services())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds stats", description=__doc__.splitlines()[0])
    parser.add_argument("--once", action="store_true", help="print one frame and exit")
    parser.add_argument("--wait", type=float, default=5.0,
                        help="seconds to wait for the first frames (default 5)")
    parser.add_argument("--services", nargs="*", default=None, metavar="SERVICE",
                        help="with --once: wait for a frame of each of these (e.g. sim)")
    args = parser.parse_args(argv)
    if not 0 < args.wait < 3600:
        parser.error("--wait must be in (0, 3600) s")
    with SkillClient(timeout=min(args.wait, 10.0)) as client, TelemetryFeed(client) as feed:
        if args.services:
            feed.wait(*args.services, timeout=args.wait)
        else:
            deadline = time.monotonic() + args.wait
            while not any(v.frame for v in feed.services()) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(min(1.2, args.wait))  # a second more: every service's frame comes
        if not any(v.frame for v in feed.services()):
            print(f"rsds stats: no telemetry within {args.wait:.0f} s (is the stack up? "
                  "RSDS_TELEMETRY=0 turns it off)", file=sys.stderr)
            return 1
        if args.once:
            print(render(feed))
            return 0
        while True:
            sys.stdout.write(CLEAR + time.strftime("%H:%M:%S ") + "rsds stats (Ctrl-C ends)\n"
                             + render(feed) + "\n")
            sys.stdout.flush()
            time.sleep(1.0)
