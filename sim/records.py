"""Per-tick records of an execution, and the peak commanded jerk (kept even without records)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Records", "Recorder", "PeakJerk"]


@dataclass(frozen=True)
class Records:
    """Per-tick records, N ticks: time (N,) s since start, measured (N, 7) and reference (N, 7)
    poses, twist (N, 6) commanded by Ruckig, target (N, 6) the twist asked of Ruckig, jerk
    (N, 6) commanded; linear parts m/s, m/s^3, angular rad/s, rad/s^3, world frame."""

    time: np.ndarray
    measured: np.ndarray
    reference: np.ndarray
    twist: np.ndarray
    target: np.ndarray
    jerk: np.ndarray


class Recorder:
    """Collects `Records` tick by tick into buffers that double when full (no per-tick lists)."""

    _WIDTHS = {"time": 1, "measured": 7, "reference": 7, "twist": 6, "target": 6, "jerk": 6}

    def __init__(self, capacity: int = 4096) -> None:
        self.n = 0
        self.buf = {k: np.empty((capacity, w)) for k, w in self._WIDTHS.items()}

    def add(self, t, measured_p, measured_q, ref_p, ref_q, twist, target, jerk) -> None:
        n = self.n
        if n == len(self.buf["time"]):
            self.buf = {k: np.concatenate((b, np.empty_like(b))) for k, b in self.buf.items()}
        b = self.buf
        b["time"][n, 0] = t
        m = b["measured"][n]
        m[:3] = measured_p
        m[3:] = measured_q
        r = b["reference"][n]
        r[:3] = ref_p
        r[3:] = ref_q
        b["twist"][n] = twist
        b["target"][n] = target
        b["jerk"][n] = jerk
        self.n = n + 1

    def records(self) -> Records:
        n = self.n
        b = {k: v[:n].copy() for k, v in self.buf.items()}
        b["time"] = b["time"][:, 0]
        return Records(**b)


class PeakJerk:
    """The largest commanded jerk norms so far: linear m/s^3, angular rad/s^3."""

    def __init__(self) -> None:
        self.linear = 0.0
        self.angular = 0.0

    def add(self, jerk) -> None:
        """Take one tick's commanded jerk (6,); scalar maths, as this runs every tick."""
        jl = math.sqrt(jerk[0] ** 2 + jerk[1] ** 2 + jerk[2] ** 2)
        ja = math.sqrt(jerk[3] ** 2 + jerk[4] ** 2 + jerk[5] ** 2)
        if jl > self.linear:
            self.linear = jl
        if ja > self.angular:
            self.angular = ja
