"""The simulator service: a PyBullet Panda that executes skills, over Zenoh.

One control thread owns PyBullet (the main thread). It runs at 1 kHz: with no execution it
holds the robot where it is (in real time); with one, it steps the `sim.Executor`, which asks
the skill server for the velocity at the measured state each query tick. Query workers
validate requests and hand anything that touches PyBullet to the control thread as a command.
The execute action and its goals live in goals.py; the session, the state, perturb, reset
and camera here.

Keys (see docs/protocol.md), robot id default ``panda``:
  robot/<id>/state         publisher (>= 100 Hz) and queryable (the latest state)
  robot/<id>/execute       {skill, goal, timeout?, position_tolerance?, orientation_tolerance?,
                           clock?} -> {goal_id, status: "accepted"}; a new goal preempts the
                           running one
  robot/<id>/goal/<g>/feedback  publisher (>= 10 Hz, and at the end)
  robot/<id>/goal/<g>/result    queryable: the current or final result {records?: bool}
  robot/<id>/goal/<g>/shift     {goal}  a new goal for the running execution
  robot/<id>/goal/<g>/cancel    {}
  robot/<id>/perturb       {force, torque, duration}  world frame, N, Nm, s
  robot/<id>/reset         {joints?}  home posture or the given joints (rad); cancels a goal
  robot/<id>/camera        {width?, height?}  -> {image: (H, W, 3) uint8}
  robot/<id>/teach, guide, teach/<t>/{stop,cancel,result}  hand guiding (teach.py)
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import queue
import threading
import time

import numpy as np
import zenoh

import sim
from protocol import ErrorCode, ProtocolError, decode, encode, encode_array
from protocol.messages import get_float
from realtime import set_realtime_priority
from services.runtime import Service, add_realtime_argument, payload_of, running, setup_logging
from services.sim.goals import Goals, get_vector
from services.sim.teach import Teaching
from services.telemetry import LoopMeter, start_publisher, telemetry_enabled

SERVICE = "sim"
STATE_PERIOD = 0.01  # s: state at 100 Hz
# lock-step executions: two velocity queries in flight, the command two query periods (2 ms)
# behind the state. With one in flight a learned skill's tick is the whole round trip; two
# hide it behind the physics (a 2-core Zen 5 host: the loop 2.7-3.4x -> 4.1-4.7x real time,
# executions through the services 2.7x -> 3.4x; docs/performance.md "Issue 17 measured again
# on a Zen 5 host"). Still reproducible: the answers are taken in the order asked.
DEFAULT_PIPELINE_DEPTH = 2


class SimService:
    def __init__(self, service: Service, *, robot_id: str, clock: sim.Clock, query_period: float,
                 gui: bool = False, pipeline: bool = True,
                 pipeline_depth: int = DEFAULT_PIPELINE_DEPTH):
        self.service = service
        self.keys = service.keys
        self.robot_id = robot_id
        self.sim = sim.Simulation(gui=gui)
        self.robot = sim.Robot(self.sim)
        # one schedule across idle holding and executions
        self.pacer = sim.Pacer(self.sim.time_step)
        self._commands: queue.Queue = queue.Queue()
        self.meter = LoopMeter() if telemetry_enabled() else None  # services/telemetry.py
        self.goals = Goals(service, self.robot, self.pacer, self._call, robot_id=robot_id,
                           clock=clock, query_period=query_period, pipeline=pipeline,
                           pipeline_depth=pipeline_depth,
                           meter=self.meter)
        # teach and record (services/sim/teach.py); teach mode and executions exclude each other
        self.teaching = Teaching(service, self.robot, self.pacer, self._call, robot_id=robot_id,
                                 clock=clock, running_goal=lambda: self.goals.running)
        self.goals.busy = self.teaching.busy
        self._state_msg: dict = {}
        k = self.keys
        self._state_pub = service.session.declare_publisher(k.robot(robot_id, "state"))
        service.on_close(self._state_pub.undeclare)
        service.serve(k.robot(robot_id, "state"), lambda q: self._state_msg or self._make_state())
        service.serve(k.robot(robot_id, "execute"), self.goals.execute)
        service.serve(k.goal_any(robot_id, "result"), self.goals.result)
        service.serve(k.goal_any(robot_id, "shift"), self.goals.shift)
        service.serve(k.goal_any(robot_id, "cancel"), self.goals.cancel)
        service.serve(k.robot(robot_id, "perturb"), self._perturb)
        service.serve(k.robot(robot_id, "reset"), self._reset)
        service.serve(k.robot(robot_id, "camera"), self._camera)
        if self.meter is not None:
            start_publisher(service, self._telemetry)

    def _telemetry(self, period_s: float) -> dict:
        """The control loop's telemetry fields (the publisher's thread)."""
        goal = self.goals.running
        execution = None
        if goal is not None:
            fb = goal.executor.feedback()
            execution = {"goal_id": goal.gid, "skill": goal.skill, "status": fb.status.value,
                         "position_error": fb.position_error,
                         "orientation_error": fb.orientation_error,
                         "model_version": goal.source.model_version}
        return {"robot": self.robot_id, **self.meter.frame(self.pacer.overruns, period_s),
                "execution": execution}

    # -- commands into the control thread -----------------------------------------------------
    def _call(self, fn, timeout: float = 10.0):
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._commands.put((fn, future))
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            raise ProtocolError(ErrorCode.BUSY,
                                "the control thread did not take the command in time") from None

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
    def _perturb(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query), required=("force",))
        force = get_vector(msg, "force", 3)
        torque = get_vector(msg, "torque", 3, default=[0.0, 0.0, 0.0])
        duration = get_float(msg, "duration", default=0.2, low=0.0, high=10.0)
        if np.linalg.norm(force) > 200.0 or np.linalg.norm(torque) > 50.0:
            raise ProtocolError(ErrorCode.INVALID_ARGUMENT,
                                "perturbation limited to 200 N and 50 Nm")
        self.sim.apply_wrench(force, torque, duration)  # thread-safe by design
        return {"status": "applied", "sim_time": self.sim.time}

    def _reset(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query)) if query.payload is not None else {}
        joints = get_vector(msg, "joints", 7) if msg.get("joints") is not None else None

        def reset():
            self.goals.stop()
            self.teaching.end()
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
        goal = self.goals.running
        return {
            "robot": self.robot_id, "time": s.time, "pose": s.pose.tolist(),
            "twist": s.tool_twist.tolist(), "joint_positions": s.joint_positions.tolist(),
            "joint_velocities": s.joint_velocities.tolist(),
            "goal_id": goal.gid if goal else None,
            "wrench_active": self.sim.wrench_active,
            "stamp": time.time(),  # Unix time it was taken: a viewer's latency (docs/protocol.md)
        }

    def run(self, stop: threading.Event) -> None:
        last_state = 0.0
        meter = self.meter
        while not stop.is_set():
            self._drain()
            if meter is not None:
                meter.ticks += 1
            if not self.goals.step() and not self.teaching.step():
                # hold where the reference is (braking within limits), in real time; at rest
                # only the clock steps (Robot.hold): the idle loop then costs a few % of a core
                self.robot.hold()
                self.pacer.wait()
            now = time.monotonic()
            if now - last_state >= STATE_PERIOD:
                self._state_msg = self._make_state()
                self._state_pub.put(encode(self._state_msg))
                last_state = now

    def close(self) -> None:
        self.sim.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds serve sim",
                                     description="PyBullet Panda simulator service")
    parser.add_argument("--robot", default=os.environ.get("RSDS_ROBOT", "panda"),
                        help="robot id in the keys")
    parser.add_argument("--clock", choices=[c.value for c in sim.Clock],
                        default=os.environ.get("RSDS_SIM_CLOCK", sim.Clock.REALTIME.value),
                        help="default clock of executions (a request may choose another)")
    parser.add_argument("--query-period", type=float,
                        default=os.environ.get("RSDS_QUERY_PERIOD", "0.001"),
                        help="seconds between velocity queries (default: every 1 ms tick)")
    parser.add_argument("--gui", action="store_true", help="open PyBullet's window")
    parser.add_argument("--no-pipeline", action="store_true",
                        help="lock-step: wait for each answer before stepping (default: the "
                             "queries travel while the physics steps, the command "
                             "--pipeline-depth query periods behind)")
    parser.add_argument("--pipeline-depth", type=int,
                        default=os.environ.get("RSDS_PIPELINE_DEPTH", str(DEFAULT_PIPELINE_DEPTH)),
                        help="lock-step: queries in flight at once, the command that many query "
                             f"periods behind (1-{sim.MAX_PIPELINE_DEPTH}; 2 hides a round trip "
                             "up to twice the physics' tick; default $RSDS_PIPELINE_DEPTH or "
                             f"{DEFAULT_PIPELINE_DEPTH})")
    parser.add_argument("--log-level", default=os.environ.get("RSDS_LOG_LEVEL", "INFO"))
    add_realtime_argument(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    if not (1e-3 <= args.query_period <= 1.0):
        parser.error("--query-period must be in [0.001, 1] s")
    if not 1 <= args.pipeline_depth <= sim.MAX_PIPELINE_DEPTH:
        parser.error(f"--pipeline-depth must be in [1, {sim.MAX_PIPELINE_DEPTH}]")
    if args.realtime_priority:  # before the session opens: Zenoh's threads inherit it
        set_realtime_priority(args.realtime_priority)
    with running(Service(SERVICE)) as service:
        node = SimService(service, robot_id=args.robot, clock=sim.Clock(args.clock),
                          query_period=args.query_period, gui=args.gui,
                          pipeline=not args.no_pipeline, pipeline_depth=args.pipeline_depth)
        service.on_close(node.close)
        service.announce()
        node.run(service.stop_event)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
