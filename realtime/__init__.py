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

Real-time mode also holds a CPU wake-up latency request of 0 us (``hold_cpu_latency``): an idle
CPU then waits in its shallowest state instead of sleeping deeply, as real-time Linux setups
configure (cyclictest does the same). A 1 kHz loop idles most of each millisecond; woken from a
deep state its core has lost its caches (in a virtual machine the host has descheduled it),
and a learned skill's query then took 89-111 us of compute instead of 34 (docs/performance.md,
"Idle CPUs"). The price: idle cores stay awake, drawing power (in a VM: the host's CPU time).
"""

from __future__ import annotations

import logging
import os
import struct

log = logging.getLogger("rsds")

MAX_PRIORITY = 98  # 99 is left to the kernel's own watchdogs
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"  # Linux PM QoS: held open, the request stands
_cpu_latency_fd: int | None = None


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
    refusal (no permission, not Linux) is logged and leaves the scheduling as it was. An
    accepted priority above 0 also holds the CPU wake-up latency at 0 us (``hold_cpu_latency``,
    for the whole process and the machine)."""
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
        hold_cpu_latency(0)
    return True


def hold_cpu_latency(max_us: int = 0) -> bool:
    """Keep every CPU of the machine out of idle states that take longer than ``max_us`` to
    leave, until this process exits or calls ``release_cpu_latency`` (module docstring). True
    if the request is held; without permission (root) or the device it is logged and False."""
    global _cpu_latency_fd
    if not isinstance(max_us, int) or isinstance(max_us, bool) or not 0 <= max_us < 2 ** 31:
        raise ValueError(f"CPU latency must be a non-negative integer (us), got {max_us!r}")
    release_cpu_latency()
    try:
        fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY)
    except OSError as exc:
        log.warning("CPU wake-up latency not held (%s: %s): idle CPUs may sleep deeply",
                    CPU_LATENCY_DEVICE, exc.strerror)
        return False
    os.write(fd, struct.pack("i", max_us))  # the kernel reads a native s32
    _cpu_latency_fd = fd
    log.info("holding CPU wake-up latency at %d us", max_us)
    return True


def release_cpu_latency() -> None:
    """Drop the request of ``hold_cpu_latency`` (nothing if none is held)."""
    global _cpu_latency_fd
    if _cpu_latency_fd is not None:
        os.close(_cpu_latency_fd)
        _cpu_latency_fd = None


def normal_priority() -> None:
    """Return the calling thread to normal scheduling: for background work (model loading,
    compiling) in a process whose loop runs real-time, so that it never delays the loop."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        set_realtime_priority(0)
