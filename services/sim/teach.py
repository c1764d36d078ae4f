"""The simulator's teach action: hand guiding and recording, from start to the demonstration.

    robot/<id>/teach              {rate_hz?, task?, clock?} -> {teach_id, status: "accepted"}
    robot/<id>/guide              {teach_id, pose}, {teach_id, poses, times} or
                                  {teach_id, poses, speed, angular_speed?, settle?}
                                  -> {status: "guided", duration}
    robot/<id>/teach/<t>/stop     {} -> the result, carrying the demonstration
    robot/<id>/teach/<t>/cancel   {} -> the result, status canceled (the samples dropped)
    robot/<id>/teach/<t>/result   {} -> status, samples so far, guide_remaining_s; or the result

Statuses are the execution's words (protocol.status.ExecutionStatus): accepted, executing
(recording), succeeded (stopped, with the demonstration), canceled. The demonstration is the
measured tool pose at `rate_hz` of simulation time, with its times and metadata.

Clock: ``realtime`` paces the ticks at 1 kHz wall time; ``lockstep`` steps as fast as it can
while a guide path plays and freezes the simulation between guides (reproducible and quick).
Query workers check requests; what touches PyBullet runs on the control thread (`call`).
"""

from __future__ import annotations

import datetime
import logging
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh

import sim
from protocol import ErrorCode, ExecutionStatus, ProtocolError, decode, decode_array, encode_array
from protocol.messages import get_float, get_str
from services.runtime import Service, payload_of

log = logging.getLogger("rsds.sim.teach")

MAX_GUIDE_POSES = 100_000
MAX_GUIDE_SECONDS = 600.0
MAX_KEPT = 20  # ended teach sessions whose results stay queryable


def _invalid(message: str) -> ProtocolError:
    return ProtocolError(ErrorCode.INVALID_ARGUMENT, message)


@dataclass
class Session:
    tid: str
    mode: sim.TeachMode
    recording: sim.Recording
    task: str
    clock: sim.Clock
    started: str  # ISO 8601 UTC wall time
    result: dict | None = None


class Teaching:
    """The teach sessions of one robot. `busy()` says why an execution may not start now."""

    def __init__(self, service: Service, robot: sim.Robot, pacer: sim.Pacer, call: Callable,
                 *, robot_id: str, clock: sim.Clock, running_goal: Callable) -> None:
        self.service = service
        self.keys = service.keys
        self.robot = robot
        self.pacer = pacer
        self._call = call
        self.robot_id = robot_id
        self.clock = clock
        self._running_goal = running_goal  # () -> the running goal or None
        self._sessions: dict[str, Session] = {}
        self._active: Session | None = None
        k = self.keys
        service.serve(k.robot(robot_id, "teach"), self.start)
        service.serve(k.robot(robot_id, "guide"), self.guide)
        service.serve(k.teach_any(robot_id, "stop"), self.stop)
        service.serve(k.teach_any(robot_id, "cancel"), self.cancel)
        service.serve(k.teach_any(robot_id, "result"), self.result)

    def busy(self) -> str | None:
        """Why an execution cannot start (teach mode is on), or None. Control thread."""
        self._settle()
        if self.robot.teach is not None:
            return "the robot is in teach mode; stop the teach session before executing"
        return None

    def _settle(self) -> None:
        """Finish leaving teach mode at once if its session has ended (the blend's last ms)."""
        session, mode = self._active, self.robot.teach
        if mode is not None and session is not None and session.result is not None:
            while self.robot.teach is not None:
                mode.step()

    # -- handlers (query worker threads) -----------------------------------------------------
    def start(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query)) if query.payload is not None else {}
        rate = get_float(msg, "rate_hz", default=10.0)
        try:
            sim.Recording(rate)
            clock = sim.Clock(get_str(msg, "clock", self.clock.value))
        except ValueError as exc:
            raise _invalid(str(exc)) from None
        task = get_str(msg, "task", "")
        tid = uuid.uuid4().hex[:12]

        def begin() -> None:
            goal = self._running_goal()
            if goal is not None:
                raise _invalid(f"the robot is executing goal {goal.gid}; cancel it before "
                               "teaching")
            self._settle()
            if self.robot.teach is not None:
                raise _invalid("the robot is already in teach mode (another teach session)")
            now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
            session = Session(tid, sim.TeachMode(self.robot), sim.Recording(rate), task, clock,
                              now)
            self._sessions[tid] = session
            self._active = session
            while len(self._sessions) > MAX_KEPT:
                self._sessions.pop(next(iter(self._sessions)))

        self._call(begin)
        log.info("teach %s: recording at %g Hz (%s)", tid, rate, clock.value)
        return {"teach_id": tid, "status": ExecutionStatus.ACCEPTED.value, "rate_hz": rate,
                "robot": self.robot_id}

    def guide(self, query: zenoh.Query) -> dict:
        msg = decode(payload_of(query), required=("teach_id",))
        session = self._session(get_str(msg, "teach_id"), running=True)
        path = self._path(msg)
        self._call(lambda: session.mode.guide(path))
        return {"teach_id": session.tid, "status": "guided", "duration": path.duration}

    def stop(self, query: zenoh.Query) -> dict:
        session = self._session(self.keys.name_at(str(query.key_expr), 3), running=True)

        def end() -> dict:
            n = len(session.recording)
            if n < 2:
                raise _invalid(f"recording: {n} sample(s) so far, a demonstration needs at "
                               "least 2; guide the robot longer before stopping")
            return self._finish(session, ExecutionStatus.SUCCEEDED)

        return self._call(end)

    def cancel(self, query: zenoh.Query) -> dict:
        session = self._session(self.keys.name_at(str(query.key_expr), 3), running=True)
        return self._call(lambda: self._finish(session, ExecutionStatus.CANCELED))

    def result(self, query: zenoh.Query) -> dict:
        session = self._session(self.keys.name_at(str(query.key_expr), 3))
        if session.result is not None:
            return session.result
        return {"teach_id": session.tid, "status": ExecutionStatus.EXECUTING.value,
                "samples": len(session.recording), "phase": session.mode.phase.value,
                "guide_remaining_s": session.mode.guide_remaining_s,
                "sim_time": self.robot.sim.time}

    # -- checks ---------------------------------------------------------------------------------
    def _session(self, tid: str, running: bool = False) -> Session:
        session = self._sessions.get(tid)
        if session is None:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"unknown teach session {tid!r} (stop "
                                "without a start?)")
        if running and session.result is not None:
            raise _invalid(f"teach session {tid} has ended ({session.result['status']})")
        return session

    def _path(self, msg: dict) -> sim.GuidePath:
        if "pose" in msg:
            path = sim.GuidePath(self._guide_poses(msg, "pose"), np.zeros(1))
        elif "poses" in msg and "times" in msg:
            poses = self._guide_poses(msg, "poses")
            times = _array(msg["times"], "times").reshape(-1)
            if len(times) != len(poses):
                raise _invalid(f"times: {len(times)} values for {len(poses)} poses")
            try:
                path = sim.GuidePath(poses, times)
            except ValueError as exc:
                raise _invalid(f"times: {exc}") from None
        elif "poses" in msg and "speed" in msg:  # waypoints, moved through as a hand does
            waypoints = self._guide_poses(msg, "poses")
            speeds = [get_float(msg, "speed"), get_float(msg, "angular_speed", default=0.5),
                      get_float(msg, "settle", default=0.5)]
            if not (speeds[0] > 0 and speeds[1] > 0 and speeds[2] >= 0):
                raise _invalid("speed and angular_speed must be > 0, settle >= 0")
            path = sim.path_through(waypoints, *speeds)
        else:
            raise ProtocolError(ErrorCode.MALFORMED,
                                "guide needs pose, poses and times, or poses and speed")
        if not (np.isfinite(path.times).all() and path.duration <= MAX_GUIDE_SECONDS):
            raise _invalid(f"times: finite and at most {MAX_GUIDE_SECONDS} s")
        return path

    @staticmethod
    def _guide_poses(msg: dict, field: str) -> np.ndarray:
        """The guide's poses, each a valid pose inside the workspace (named by its field)."""
        poses = _poses(msg[field], field)
        workspace = sim.Workspace()
        for i, p in enumerate(poses):
            what = field if field == "pose" else f"{field}[{i}]"
            try:
                poses[i] = sim.validate_goal(p, workspace, what)
            except ValueError as exc:
                raise _invalid(f"guide {exc}") from None
        return poses

    # -- the control thread --------------------------------------------------------------------
    def step(self) -> bool:
        """One tick of teach mode (paced in real time); False if teach mode is off."""
        mode = self.robot.teach
        if mode is None:
            return False
        session = self._active
        recording = session is not None and session.result is None
        if (session is not None and session.clock is sim.Clock.LOCKSTEP
                and mode.phase is sim.TeachPhase.TEACHING and mode.guide_remaining_s <= 0.0):
            time.sleep(0.001)  # lock-step: the simulation waits for the next guide
            return True
        mode.step()
        if recording and mode.phase is not sim.TeachPhase.ENTERING:
            session.recording.add(self.robot.state)
        if session is None or session.clock is sim.Clock.REALTIME:
            self.pacer.wait()
        return True

    def end(self) -> None:
        """End any session at once (a reset): canceled, teach mode left without blending."""
        session = self._active
        if session is not None and session.result is None:
            self._finish(session, ExecutionStatus.CANCELED)
        self._settle()

    def _finish(self, session: Session, status: ExecutionStatus) -> dict:
        session.mode.leave()
        rec = session.recording
        result = {"teach_id": session.tid, "status": status.value, "robot": self.robot_id,
                  "rate_hz": rec.rate_hz, "task": session.task, "started": session.started,
                  "samples": len(rec), "duration": float(rec.times[-1]) if len(rec) else 0.0}
        if status is ExecutionStatus.SUCCEEDED:
            result["times"] = encode_array(rec.times)
            result["poses"] = encode_array(rec.poses)
        session.result = result
        log.info("teach %s %s: %d samples", session.tid, status.value, len(rec))
        return result


def _array(value, field: str) -> np.ndarray:
    if isinstance(value, dict):
        return np.asarray(decode_array(value, field), dtype=np.float64)
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ProtocolError(ErrorCode.MALFORMED, f"{field} must be numbers") from None


def _poses(value, field: str) -> np.ndarray:
    poses = _array(value, field)
    poses = poses.reshape(1, -1) if poses.ndim == 1 else poses
    if poses.ndim != 2 or poses.shape[1] != 7 or not 1 <= len(poses) <= MAX_GUIDE_POSES:
        raise _invalid(f"{field} must be 7 values (px, py, pz, qx, qy, qz, qw) per pose, "
                       f"1 to {MAX_GUIDE_POSES} poses, got shape {list(poses.shape)}")
    return poses.copy()
