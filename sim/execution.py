"""What an execution is run with and reports: its clock, options, status and feedback."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from .goal import Workspace

__all__ = ["ExecutionStatus", "Clock", "ExecutorOptions", "Feedback", "MAX_PIPELINE_DEPTH"]

MAX_PIPELINE_DEPTH = 4  # queries in flight at once (a remote source keeps that many)


class ExecutionStatus(enum.Enum):
    ACCEPTED = "accepted"
    EXECUTING = "executing"
    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    CANCELED = "canceled"

    @property
    def terminal(self) -> bool:
        return self in (ExecutionStatus.SUCCEEDED, ExecutionStatus.ABORTED,
                        ExecutionStatus.CANCELED)


class Clock(enum.Enum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


@dataclass(frozen=True)
class ExecutorOptions:
    clock: Clock = Clock.LOCKSTEP
    query_period_s: float = 0.001  # s; one query per control tick by default
    position_tolerance: float = 0.01  # m
    orientation_tolerance: float = math.radians(2.0)  # rad
    rest_linear_speed: float = 0.01  # m/s, "nearly at rest"
    rest_angular_speed: float = 0.05  # rad/s
    timeout_s: float = 30.0  # s of simulation time, then ABORTED
    lockstep_answer_timeout_s: float = 10.0  # s wall; LOCKSTEP aborts if an answer takes longer
    # LOCKSTEP only: send the query for this tick's state, then step the physics with the
    # previous answer while it travels, and wait for it at the next query tick. The command
    # lags the state by one query period (1 ms, a real robot's bus has as much) and a tick
    # costs max(physics, round trip) instead of their sum; still reproducible.
    pipeline: bool = False
    # LOCKSTEP with pipeline: how many queries travel at once (the command lags the state by
    # as many query periods). 2 hides a round trip up to twice the physics' tick: the tick
    # costs max(physics, round trip / depth). A source answers them in order (`poll_next`).
    pipeline_depth: int = 1
    stale_after_s: float = 0.05  # s wall; REALTIME: target twist -> 0 (and query re-sent)
    abort_after_s: float = 1.0  # s wall; REALTIME: no answer this long -> ABORTED
    record: bool = True  # keep per-tick records
    workspace: Workspace = field(default_factory=Workspace)

    def __post_init__(self) -> None:
        try:  # accept the wire form too: "lockstep" / "realtime"
            object.__setattr__(self, "clock", Clock(self.clock))
        except ValueError:
            raise ValueError(f"clock must be one of {[c.value for c in Clock]}, "
                             f"got {self.clock!r}") from None
        for name in ("query_period_s", "position_tolerance", "orientation_tolerance",
                     "rest_linear_speed", "rest_angular_speed", "timeout_s",
                     "lockstep_answer_timeout_s", "stale_after_s", "abort_after_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (isinstance(self.pipeline_depth, int) and 1 <= self.pipeline_depth
                <= MAX_PIPELINE_DEPTH):
            raise ValueError(f"pipeline_depth must be an integer in [1, {MAX_PIPELINE_DEPTH}], "
                             f"got {self.pipeline_depth!r}")
        if self.abort_after_s < self.stale_after_s:
            raise ValueError("abort_after_s must be >= stale_after_s")


@dataclass(frozen=True)
class Feedback:
    """A snapshot for clients: status, time since start (s, simulation), measured pose (7,),
    distances to the goal (m, rad), the goal (7,), the reason of a terminal status."""

    status: ExecutionStatus
    time_s: float
    pose: np.ndarray
    position_error: float
    orientation_error: float
    goal: np.ndarray
    reason: str
