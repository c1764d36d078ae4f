"""The simulator service: a PyBullet Panda that executes skills, over Zenoh.

One control thread owns PyBullet (the main thread). It runs at 1 kHz: with no execution it
holds the robot where it is (in real time); with one, it steps the `sim.Executor`, which asks the
skill server for the velocity at the measured state each query tick. Query workers validate
requests and hand anything that touches PyBullet to the control thread as a command.

Keys (see docs/protocol.md), robot id default ``panda``:
  robot/<id>/state         publisher (>= 100 Hz) and queryable (the latest state)
  robot/<id>/execute       {skill, goal, timeout?, position_tolerance?, orientation_tolerance?, clock?}
                           -> {goal_id, status: "accepted"}; a new goal preempts the running one
  robot/<id>/goal/<g>/feedback  publisher (>= 10 Hz, and at the end)
  robot/<id>/goal/<g>/result    queryable: the current or final result {records?: bool}
  robot/<id>/goal/<g>/shift     {goal}  a new goal for the running execution
  robot/<id>/goal/<g>/cancel    {}
  robot/<id>/perturb       {force, torque, duration}  world frame, N, Nm, s
  robot/<id>/reset         {joints?}  home posture or the given joints (rad); cancels a goal
  robot/<id>/camera        {width?, height?}  -> {image: (H, W, 3) uint8}
"""

from __future__ import annotations

import argparse
import concurrent.futures
import logging
import math
import os
import queue
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np
import zenoh

import sim
from protocol import (
    ErrorCode,
    ProtocolError,
    decode,
    decode_array,
    encode,
    encode_array,
    parse_error,
)
from protocol.messages import get_float, get_str
from realtime import set_realtime_priority
from services.runtime import Service, add_realtime_argument, payload_of, running, setup_logging
from services.sim.remote_source import RemoteVelocitySource

log = logging.getLogger("rsds.sim")

SERVICE = "sim"
STATE_PERIOD = 0.01  # s: state at 100 Hz
FEEDBACK_PERIOD = 0.05  # s: feedback at 20 Hz
MAX_EXECUTION_TIMEOUT = 600.0  # s
RECORD_STRIDE = 10  # records travel at 100 Hz
MAX_KEPT_GOALS = 100  # ended goals whose results stay queryable


def _vector(msg: dict, field_: str, n: int, default=None) -> np.ndarray:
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
        raise ProtocolError(ErrorCode.INVALID_ARGUMENT, f"{field_} must be {n} numbers, got shape {list(np.shape(arr))}")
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


class SimService:
    def __init__(self, service: Service, *, robot_id: str, clock: sim.Clock, query_period: float,
                 gui: bool = False, pipeline: bool = True):
        self.service = service
        self.keys = service.keys
        self.robot_id = robot_id
        self.clock = clock
        self.query_period = query_period
        self.pipeline = pipeline
        self.sim = sim.Simulation(gui=gui)
        self.robot = sim.Robot(self.sim)
        self.pacer = sim.Pacer(self.sim.time_step)  # one schedule across idle holding and executions
        self._commands: queue.Queue = queue.Queue()
        self._goals: dict[str, Goal] = {}  # every goal of this run, for result queries
        self._active: Goal | None = None
        self._state_msg: dict = {}
        session = service.session
        k = self.keys
        self._state_pub = session.declare_publisher(k.robot(robot_id, "state"))
        service.on_close(self._state_pub.undeclare)
        service.serve(k.robot(robot_id, "state"), lambda q: self._state_msg or self._make_state())
        service.serve(k.robot(robot_id, "execute"), self._execute)
        service.serve(k.goal_any(robot_id, "result"), self._result)
        service.serve(k.goal_any(robot_id, "shift"), self._shift)
        service.serve(k.goal_any(robot_id, "cancel"), self._cancel)
        service.serve(k.robot(robot_id, "perturb"), self._perturb)
        service.serve(k.robot(robot_id, "reset"), self._reset)
        service.serve(k.robot(robot_id, "camera"), self._camera)

    # -- commands into the control thread -----------------------------------------------------
    def _call(self, fn, timeout: float = 10.0):
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._commands.put((fn, future))
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            raise ProtocolError(ErrorCode.BUSY, "the control thread did not take the command in time") from None

    def _drain(self) -> None:
        while True:
            try:
                fn, future = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                future.set_result(fn())
            except Exception as exc:
                future.set_exception(exc)

    # -- handlers (query worker threads) -----------------------------------------------------
    def _execute(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query), required=("skill", "goal"))
        skill = get_str(msg, "skill")
        goal = _vector(msg, "goal", 7)
        timeout = get_float(msg, "timeout", default=30.0, low=0.1, high=MAX_EXECUTION_TIMEOUT)
        pos_tol = get_float(msg, "position_tolerance", default=0.01, low=1e-4, high=0.5)
        ori_tol = get_float(msg, "orientation_tolerance", default=math.radians(2.0), low=1e-4, high=math.pi)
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
            pipeline=self.pipeline,
        )
        gid = uuid.uuid4().hex[:12]
        source = RemoteVelocitySource(self.service.session, self.keys, skill)

        def start() -> None:
            executor = sim.Executor(self.robot, source, goal, attractor, options=options, pacer=self.pacer)
            new = Goal(gid, skill, executor, source)
            old = self._active
            if old is not None and old.result is None:
                old.preempted_by = gid
                old.executor.cancel()
                old.executor.step()  # takes the cancel: CANCELED at once
                self._finish(old)
            self._goals[gid] = new
            self._active = new
            while len(self._goals) > MAX_KEPT_GOALS:  # forget the oldest ended goals
                self._goals.pop(next(iter(self._goals)))

        try:
            self._call(start)
        except ValueError as exc:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT, str(exc)) from None
        log.info("goal %s: %s toward %s (%s)", gid, skill, np.round(goal, 4).tolist(), clock.value)
        return {"goal_id": gid, "status": sim.ExecutionStatus.ACCEPTED.value, "skill": skill}

    def _skill_attractor(self, skill: str) -> np.ndarray:
        replies = list(self.service.session.get(self.keys.info(skill), payload=encode({}), timeout=2.0))
        for reply in replies:
            if reply.ok is not None:
                info = decode(reply.ok.payload.to_bytes())
                if int(info.get("ambient_dim", 0)) != 7:
                    raise ProtocolError(ErrorCode.INVALID_ARGUMENT,
                                        f"skill {skill!r} lives on {info.get('manifold_name')}; the robot "
                                        "executes pose skills on R3xS3")
                return decode_array(info["attractor"], "attractor").astype(np.float64)
        if replies:
            code, message = parse_error(replies[0].err.payload.to_bytes())
            raise ProtocolError(ErrorCode.NOT_FOUND if code == "not_found" else ErrorCode.UNAVAILABLE, message)
        raise ProtocolError(ErrorCode.UNAVAILABLE, "no skill server answers; is it running?")

    def _goal(self, query: zenoh.Query) -> Goal:
        gid = self.keys.name_at(str(query.key_expr), 3)
        goal = self._goals.get(gid)
        if goal is None:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"unknown goal {gid!r}")
        return goal

    def _result(self, query: zenoh.Query) -> dict:
        goal = self._goal(query)
        msg = decode(payload_of(query)) if query.payload is not None else {}
        out = dict(goal.result) if goal.result is not None else self._summary(goal)
        if msg.get("records") and goal.result is not None:
            rec = goal.executor.records()
            out["records"] = {name: encode_array(getattr(rec, name)[::RECORD_STRIDE])
                              for name in ("time", "measured", "reference", "twist", "target", "jerk")}
        return out

    def _shift(self, query: zenoh.Query) -> dict:
        goal = self._goal(query)
        msg = decode(payload_of(query), required=("goal",))
        if goal.result is not None:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT, f"goal {goal.gid} has ended ({goal.result['status']})")
        try:
            goal.executor.shift_goal(_vector(msg, "goal", 7))
        except ValueError as exc:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT, str(exc)) from None
        return {"goal_id": goal.gid, "status": "shifted"}

    def _cancel(self, query: zenoh.Query) -> dict:
        goal = self._goal(query)
        goal.executor.cancel()
        return {"goal_id": goal.gid, "status": "cancel requested"}

    def _perturb(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query), required=("force",))
        force = _vector(msg, "force", 3)
        torque = _vector(msg, "torque", 3, default=[0.0, 0.0, 0.0])
        duration = get_float(msg, "duration", default=0.2, low=0.0, high=10.0)
        if np.linalg.norm(force) > 200.0 or np.linalg.norm(torque) > 50.0:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT, "perturbation limited to 200 N and 50 Nm")
        self.sim.apply_wrench(force, torque, duration)  # thread-safe by design
        return {"status": "applied", "sim_time": self.sim.time}

    def _reset(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query)) if query.payload is not None else {}
        joints = _vector(msg, "joints", 7) if msg.get("joints") is not None else None

        def reset():
            if self._active is not None and self._active.result is None:
                self._active.executor.cancel()
                self._active.executor.step()
                self._finish(self._active)
            self.robot.reset(joints)
            return self._make_state()

        try:
            return self._call(reset)
        except ValueError as exc:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT, str(exc)) from None

    def _camera(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query)) if query.payload is not None else {}
        width = int(get_float(msg, "width", default=320, low=16, high=1280))
        height = int(get_float(msg, "height", default=240, low=16, high=960))
        image = self._call(lambda: self.sim.camera_image(width, height))
        return {"image": encode_array(image), "sim_time": self.sim.time}

    # -- the control thread --------------------------------------------------------------------
    def _make_state(self) -> dict:
        s = self.robot.state
        active = self._active if self._active is not None and self._active.result is None else None
        return {
            "robot": self.robot_id, "time": s.time, "pose": s.pose.tolist(),
            "twist": s.tool_twist.tolist(), "joint_positions": s.joint_positions.tolist(),
            "joint_velocities": s.joint_velocities.tolist(),
            "goal_id": active.gid if active else None, "wrench_active": self.sim.wrench_active,
        }

    def _summary(self, goal: Goal) -> dict:
        fb = goal.executor.feedback()
        jl, ja = goal.executor.peak_jerk
        return {
            "goal_id": goal.gid, "skill": goal.skill, "status": fb.status.value, "reason": fb.reason,
            "pose": fb.pose.tolist(), "goal": fb.goal.tolist(), "position_error": fb.position_error,
            "orientation_error": fb.orientation_error, "duration": fb.time_s,
            "wall_time": time.monotonic() - goal.wall_start, "model_version": goal.source.model_version,
            "peak_jerk_linear": jl, "peak_jerk_angular": ja, "answers": goal.executor.answers,
            "ticks": goal.executor.ticks,
        }

    def _publish_feedback(self, goal: Goal) -> None:
        self.service.session.put(self.keys.goal(self.robot_id, goal.gid, "feedback"), encode(self._summary(goal)))
        goal.last_feedback = time.monotonic()

    def _finish(self, goal: Goal) -> None:
        summary = self._summary(goal)
        if goal.preempted_by:
            summary["reason"] = f"preempted by goal {goal.preempted_by}"
        if summary["status"] == "aborted" and goal.source.last_error:
            summary["reason"] += f" (last error: {goal.source.last_error})"
        goal.result = summary
        self.service.session.put(self.keys.goal(self.robot_id, goal.gid, "feedback"), encode(summary))
        log.info("goal %s %s: %s", goal.gid, summary["status"], summary["reason"])
        if self._active is goal:
            self._active = None

    def run(self, stop: threading.Event) -> None:
        last_state = 0.0
        while not stop.is_set():
            self._drain()
            goal = self._active
            if goal is not None:
                status = goal.executor.step()
                if status.terminal:
                    self._finish(goal)
                elif time.monotonic() - goal.last_feedback >= FEEDBACK_PERIOD:
                    self._publish_feedback(goal)
            else:
                self.robot.tick()  # hold where the reference is (braking within limits), in real time
                self.pacer.wait()
            now = time.monotonic()
            if now - last_state >= STATE_PERIOD:
                self._state_msg = self._make_state()
                self._state_pub.put(encode(self._state_msg))
                last_state = now

    def close(self) -> None:
        self.sim.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds serve sim", description="PyBullet Panda simulator service")
    parser.add_argument("--robot", default=os.environ.get("RSDS_ROBOT", "panda"), help="robot id in the keys")
    parser.add_argument("--clock", choices=[c.value for c in sim.Clock],
                        default=os.environ.get("RSDS_SIM_CLOCK", sim.Clock.REALTIME.value),
                        help="default clock of executions (a request may choose another)")
    parser.add_argument("--query-period", type=float, default=float(os.environ.get("RSDS_QUERY_PERIOD", "0.001")),
                        help="seconds between velocity queries (default: every 1 ms tick)")
    parser.add_argument("--gui", action="store_true", help="open PyBullet's window")
    parser.add_argument("--no-pipeline", action="store_true",
                        help="lock-step: wait for each answer before stepping (default: the query "
                             "travels while the physics steps, the command one query period behind)")
    parser.add_argument("--log-level", default=os.environ.get("RSDS_LOG_LEVEL", "INFO"))
    add_realtime_argument(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    if not (1e-3 <= args.query_period <= 1.0):
        parser.error("--query-period must be in [0.001, 1] s")
    if args.realtime_priority:  # before the session opens: Zenoh's threads inherit it
        set_realtime_priority(args.realtime_priority)
    with running(Service(SERVICE)) as service:
        node = SimService(service, robot_id=args.robot, clock=sim.Clock(args.clock),
                          query_period=args.query_period, gui=args.gui, pipeline=not args.no_pipeline)
        service.on_close(node.close)
        service.announce()
        node.run(service.stop_event)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
