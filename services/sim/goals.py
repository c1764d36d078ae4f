"""The simulator's execute action: every goal of this run, from its request to its result.

Query workers parse and check the requests (execute, result, shift, cancel); what touches
PyBullet (making the `sim.Executor`, preempting the running goal) runs on the control thread
through the service's `call`. The control thread steps the running goal (`Goals.step`), which
publishes its feedback at 20 Hz and its result when it ends.
"""

from __future__ import annotations

import logging
import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

import sim
from protocol import (
    ErrorCode,
    ExecutionStatus,
    ProtocolError,
    decode,
    decode_array,
    encode,
    encode_array,
    parse_error,
)
from protocol.messages import get_float, get_str
from services.runtime import Service, payload_of
from services.sim.remote_source import RemoteVelocitySource

log = logging.getLogger("rsds.sim")

FEEDBACK_PERIOD = 0.05  # s: feedback at 20 Hz
MAX_EXECUTION_TIMEOUT = 600.0  # s
RECORD_STRIDE = 10  # records travel at 100 Hz
MAX_KEPT_GOALS = 100  # ended goals whose results stay queryable
RECORD_NAMES = ("time", "measured", "reference", "twist", "target", "jerk")


def get_vector(msg: dict, field_: str, n: int, default=None) -> np.ndarray:
    """Field `field_` of a request as n finite float64 numbers (a list or an encoded array)."""
    value = msg.get(field_, default)
    if value is None:
        raise ProtocolError(ErrorCode.MALFORMED, f"missing field: {field_}")
    if isinstance(value, dict):
        arr = decode_array(value, field_)
    else:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ProtocolError(ErrorCode.MALFORMED, f"{field_} must be {n} numbers") from None
    arr = np.asarray(arr, dtype=np.float64).reshape(-1) if arr.ndim <= 1 else arr
    if arr.shape != (n,):
        raise ProtocolError(ErrorCode.INVALID_ARGUMENT,
                            f"{field_} must be {n} numbers, got shape {list(np.shape(arr))}")
    if not np.isfinite(arr).all():
        raise ProtocolError(ErrorCode.INVALID_ARGUMENT, f"{field_} contains NaN or Inf")
    return arr


@dataclass
class Goal:
    """One execution, from acceptance to its result."""

    gid: str
    skill: str
    executor: sim.Executor
    source: RemoteVelocitySource
    wall_start: float = field(default_factory=time.monotonic)
    result: dict | None = None
    last_feedback: float = 0.0
    preempted_by: str | None = None
    # the result's records at 100 Hz, encoded once at the end; the executor's 1 kHz buffers
    # are released then (100 kept goals held ~100 MB, and the soak saw the simulator grow)
    records: dict | None = None


class Goals:
    """The goals of one robot: the handlers of its execute action and the running goal.

    call(fn): runs fn on the control thread and returns its result (the service's queue).
    clock, query_period, pipeline, pipeline_depth: the service's defaults for every execution.
    """

    def __init__(self, service: Service, robot: sim.Robot, pacer: sim.Pacer,
                 call: Callable, *, robot_id: str, clock: sim.Clock, query_period: float,
                 pipeline: bool, pipeline_depth: int, meter=None) -> None:
        self.service = service
        self.keys = service.keys
        self.robot = robot
        self.pacer = pacer  # one schedule across idle holding and executions
        self._call = call
        self.robot_id = robot_id
        self.clock = clock
        self.query_period = query_period
        self.pipeline = pipeline
        self.pipeline_depth = pipeline_depth
        self.meter = meter  # services.telemetry.LoopMeter of the velocity answers, or None
        self.busy: Callable[[], str | None] | None = None  # why not now (teach mode), or None
        self._goals: dict[str, Goal] = {}  # every goal of this run, for result queries
        self._active: Goal | None = None

    @property
    def running(self) -> Goal | None:
        """The goal being executed, None while the robot holds."""
        active = self._active
        return active if active is not None and active.result is None else None

    # -- handlers (query worker threads) -----------------------------------------------------
    def execute(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query), required=("skill", "goal"))
        skill = get_str(msg, "skill")
        goal = get_vector(msg, "goal", 7)
        timeout = get_float(msg, "timeout", default=30.0, low=0.1, high=MAX_EXECUTION_TIMEOUT)
        pos_tol = get_float(msg, "position_tolerance", default=0.01, low=1e-4, high=0.5)
        ori_tol = get_float(msg, "orientation_tolerance", default=math.radians(2.0), low=1e-4,
                            high=math.pi)
        clock_name = get_str(msg, "clock", self.clock.value)
        try:
            clock = sim.Clock(clock_name)
            self.keys.velocity(skill)
            goal = sim.validate_goal(goal, sim.Workspace())
        except ValueError as exc:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT, str(exc)) from None
        attractor = self._skill_attractor(skill)
        options = sim.ExecutorOptions(
            clock=clock, query_period_s=self.query_period, position_tolerance=pos_tol,
            orientation_tolerance=ori_tol, timeout_s=timeout, lockstep_answer_timeout_s=2.0,
            pipeline=self.pipeline, pipeline_depth=self.pipeline_depth,
        )
        gid = uuid.uuid4().hex[:12]
        source = RemoteVelocitySource(self.service.session, self.keys, skill, meter=self.meter)

        def start() -> None:
            why = self.busy() if self.busy is not None else None
            if why:
                raise ProtocolError(ErrorCode.INVALID_ARGUMENT, why)
            executor = sim.Executor(self.robot, source, goal, attractor, options=options,
                                    pacer=self.pacer)
            self.stop(preempted_by=gid)
            new = Goal(gid, skill, executor, source)
            self._goals[gid] = new
            self._active = new
            while len(self._goals) > MAX_KEPT_GOALS:  # forget the oldest ended goals
                self._goals.pop(next(iter(self._goals)))

        try:
            self._call(start)
        except BaseException as exc:
            source.close()  # never started: its querier goes now
            if isinstance(exc, ValueError):
                raise ProtocolError(ErrorCode.INVALID_ARGUMENT, str(exc)) from None
            raise
        log.info("goal %s: %s toward %s (%s)", gid, skill, np.round(goal, 4).tolist(),
                 clock.value)
        return {"goal_id": gid, "status": ExecutionStatus.ACCEPTED.value, "skill": skill}

    def _skill_attractor(self, skill: str) -> np.ndarray:
        replies = list(self.service.session.get(self.keys.info(skill), payload=encode({}),
                                                timeout=2.0))
        for reply in replies:
            if reply.ok is not None:
                info = decode(reply.ok.payload.to_bytes())
                if int(info.get("ambient_dim", 0)) != 7:
                    raise ProtocolError(ErrorCode.INVALID_ARGUMENT,
                                        f"skill {skill!r} lives on {info.get('manifold_name')}; "
                                        "the robot executes pose skills on R3xS3")
                return decode_array(info["attractor"], "attractor").astype(np.float64)
        if replies:
            code, message = parse_error(replies[0].err.payload.to_bytes())
            raise ProtocolError(ErrorCode.NOT_FOUND if code == "not_found"
                                else ErrorCode.UNAVAILABLE, message)
        raise ProtocolError(ErrorCode.UNAVAILABLE, "no skill server answers; is it running?")

    def _goal(self, query: zenoh.Query) -> Goal:
        gid = self.keys.name_at(str(query.key_expr), 3)
        goal = self._goals.get(gid)
        if goal is None:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"unknown goal {gid!r}")
        return goal

    def result(self, query: zenoh.Query) -> dict:
        goal = self._goal(query)
        msg = decode(payload_of(query)) if query.payload is not None else {}
        if goal.result is None and goal.executor.status.terminal:
            # the tick that ended it is still storing its result and records (`_finish`):
            # answered now, a terminal status would come without them
            self._call(lambda: None)
        out = dict(goal.result) if goal.result is not None else self._summary(goal)
        if msg.get("records") and goal.result is not None:
            out["records"] = goal.records
        return out

    def shift(self, query: zenoh.Query) -> dict:
        goal = self._goal(query)
        msg = decode(payload_of(query), required=("goal",))
        if goal.result is not None:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT,
                                f"goal {goal.gid} has ended ({goal.result['status']})")
        try:
            goal.executor.shift_goal(get_vector(msg, "goal", 7))
        except ValueError as exc:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT, str(exc)) from None
        return {"goal_id": goal.gid, "status": "shifted"}

    def cancel(self, query: zenoh.Query) -> dict:
        goal = self._goal(query)
        goal.executor.cancel()
        return {"goal_id": goal.gid, "status": "cancel requested"}

    # -- the control thread --------------------------------------------------------------------
    def step(self) -> bool:
        """One tick of the running goal (paced by its executor); False if none runs."""
        goal = self._active
        if goal is None:
            return False
        status = goal.executor.step()
        if status.terminal:
            self._finish(goal)
        elif time.monotonic() - goal.last_feedback >= FEEDBACK_PERIOD:
            self._publish_feedback(goal)
        return True

    def stop(self, preempted_by: str | None = None) -> None:
        """End the running goal, if any, CANCELED at once (no tick) and publish its result."""
        goal = self.running
        if goal is None:
            return
        goal.preempted_by = preempted_by
        goal.executor.cancel()
        goal.executor.step()  # takes the cancel: CANCELED at once
        self._finish(goal)

    def _summary(self, goal: Goal) -> dict:
        fb = goal.executor.feedback()
        jl, ja = goal.executor.peak_jerk
        return {
            "goal_id": goal.gid, "skill": goal.skill,
            "status": ExecutionStatus(fb.status.value).value,  # sim's lifecycle -> the wire word
            "reason": fb.reason, "pose": fb.pose.tolist(), "goal": fb.goal.tolist(),
            "position_error": fb.position_error, "orientation_error": fb.orientation_error,
            "duration": fb.time_s, "wall_time": time.monotonic() - goal.wall_start,
            "model_version": goal.source.model_version, "peak_jerk_linear": jl,
            "peak_jerk_angular": ja, "answers": goal.executor.answers,
            "ticks": goal.executor.ticks,
        }

    def _publish(self, goal: Goal, summary: dict) -> None:
        key = self.keys.goal(self.robot_id, goal.gid, "feedback")
        self.service.session.put(key, encode(summary))

    def _publish_feedback(self, goal: Goal) -> None:
        self._publish(goal, self._summary(goal))
        goal.last_feedback = time.monotonic()

    def _finish(self, goal: Goal) -> None:
        summary = self._summary(goal)
        if goal.preempted_by:
            summary["reason"] = f"preempted by goal {goal.preempted_by}"
        if summary["status"] == ExecutionStatus.ABORTED.value and goal.source.last_error:
            summary["reason"] += f" (last error: {goal.source.last_error})"
        rec = goal.executor.release_records()
        goal.records = {name: encode_array(getattr(rec, name)[::RECORD_STRIDE])
                        for name in RECORD_NAMES}
        goal.result = summary
        goal.source.close()  # its querier; the result keeps what the source last said
        self._publish(goal, summary)
        log.info("goal %s %s: %s", goal.gid, summary["status"], summary["reason"])
        if self._active is goal:
            self._active = None
