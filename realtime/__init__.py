"""Real-time scheduling for a 1 kHz loop: ``set_realtime_priority(priority)``.

A leaf of the layering: standard library only, so the services, the benchmarks and a user's
own control loop can all use it (``from realtime import set_realtime_priority``).

A query round trip is 0.3-0.5 ms, but on a busy machine the scheduler can leave a woken thread
waiting for milliseconds: every other runnable process goes first. Under SCHED_FIFO the loop's
threads preempt ordinary ones the moment they wake. Measured here with two CPU-bound jobs on
the two cores: 1 kHz velocity queries missed 65-90% of their 1 ms deadlines at normal priority
and under 1% with client and server at SCHED_FIFO (docs/performance.md).

Threads inherit the policy of the thread that creates them, so call this *before* opening a
Zenoh session: then Zenoh's own I/O threads, which receive and send the queries, run at the
same priority (setting it on the worker thread alone recovered only a fraction of the misses).
Linux kernels throttle real-time threads to 95% of each second by default, so a runaway
loop cannot lock the machine up. It needs root or CAP_SYS_NICE (Docker: ``cap_add: [SYS_NICE]``
and an ``rtprio`` ulimit); without them it changes nothing and says why.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger("rsds")

MAX_PRIORITY = 98  # 99 is left to the kernel's own watchdogs


def check_priority(priority) -> int:
    """A SCHED_FIFO priority 1-98, or 0 for normal scheduling; ValueError otherwise."""
    integer = isinstance(priority, int) and not isinstance(priority, bool)
    if not integer or not 0 <= priority <= MAX_PRIORITY:
        raise ValueError("real-time priority must be an integer from 0 (off) to "
                         f"{MAX_PRIORITY}, got {priority!r}")
    return priority


def priority_from_env(default: int = 0) -> int:
    """``$RSDS_REALTIME_PRIORITY`` (0 = off), checked."""
    text = os.environ.get("RSDS_REALTIME_PRIORITY", "").strip()
    if not text:
        return default
    try:
        return check_priority(int(text))
    except ValueError:
        raise ValueError(f"RSDS_REALTIME_PRIORITY={text!r}: expected an integer from 0 (off) "
                         f"to {MAX_PRIORITY}") from None


def set_realtime_priority(priority: int) -> bool:
    """Run the calling thread (and the threads it creates from now on) under SCHED_FIFO at
    ``priority`` (1-98); 0 returns it to normal scheduling. True if the kernel accepted it; a
    refusal (no permission, not Linux) is logged and leaves the scheduling as it was."""
    priority = check_priority(priority)
    if not hasattr(os, "sched_setscheduler"):
        log.warning("real-time priority %d not set: this platform has no sched_setscheduler",
                    priority)
        return False
    policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except OSError as exc:
        log.warning("real-time priority %d not set (%s): run as root or grant CAP_SYS_NICE",
                    priority, exc.strerror)
        return False
    if priority:
        log.info("running under SCHED_FIFO priority %d", priority)
    return True


def normal_priority() -> None:
    """Return the calling thread to normal scheduling: for background work (model loading,
    compiling) in a process whose loop runs real-time, so that it never delays the loop."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        set_realtime_priority(0)
