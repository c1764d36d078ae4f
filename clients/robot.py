"""Skill execution on a robot (the simulator service): goals, feedback, results, pushes."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from clients.errors import RequestTimeout, ServiceUnavailable, SkillNotFound
from clients.pose import Pose, as_pose
from clients.transport import Transport
from protocol import EXECUTION_TERMINAL, ExecutionStatus, decode, decode_array


@dataclass(frozen=True)
class Feedback:
    """One feedback message: status, pose now, distances to the goal (m, rad), model version."""

    goal_id: str
    status: str
    pose: Pose
    goal: Pose
    position_error: float
    orientation_error: float
    time: float  # s of simulation since the start
    model_version: int | None
    reason: str

    @classmethod
    def from_msg(cls, msg: dict) -> "Feedback":
        return cls(msg["goal_id"], msg["status"], Pose.from_array(msg["pose"]),
                   Pose.from_array(msg["goal"]), float(msg["position_error"]),
                   float(msg["orientation_error"]), float(msg["duration"]),
                   msg.get("model_version"), str(msg.get("reason", "")))


@dataclass(frozen=True)
class Result:
    """How an execution ended: status, final errors (m, rad), duration (s of simulation)."""

    goal_id: str
    status: str
    reason: str
    position_error: float
    orientation_error: float
    duration: float
    wall_time: float
    final_pose: Pose
    peak_jerk_linear: float  # m/s^3, commanded
    peak_jerk_angular: float  # rad/s^3, commanded
    model_version: int | None
    records: dict = field(default_factory=dict, repr=False)

    @property
    def succeeded(self) -> bool:
        return self.status == ExecutionStatus.SUCCEEDED.value

    @classmethod
    def from_msg(cls, msg: dict) -> "Result":
        records = {k: decode_array(v, k).copy() for k, v in (msg.get("records") or {}).items()}
        return cls(msg["goal_id"], msg["status"], str(msg.get("reason", "")),
                   float(msg["position_error"]),
                   float(msg["orientation_error"]), float(msg["duration"]), float(msg["wall_time"]),
                   Pose.from_array(msg["pose"]), float(msg["peak_jerk_linear"]),
                   float(msg["peak_jerk_angular"]),
                   msg.get("model_version"), records)


# s without any simulator answering for a goal, while our session is linked, after which the
# execution counts as ended with it: shorter than anyone would wait on a dead robot.
SIM_GONE_AFTER = 1.0
# s a client-mode session may be without its router (the host's router restarting under the
# process manager: a second or two) before the execution counts as lost with the link; while
# unlinked, the simulator's silence is not counted (it runs on, behind the same router).
ROUTER_GONE_AFTER = 15.0


class Execution:
    """A running skill execution. Made by `SkillClient.execute`; do not build one yourself.

    ``transport``: the client's `clients.transport.Transport`.
    """

    def __init__(self, transport: Transport, robot: str, goal_id: str, skill: str):
        self._transport = transport
        self.robot = robot
        self.goal_id = goal_id
        self.skill = skill
        self._cond = threading.Condition()
        self._feedback: Feedback | None = None
        self._final: dict | None = None
        self._silent_since: float | None = None  # when the simulator stopped answering
        self._unlinked_since: float | None = None  # when our session lost its router
        self.history: list[Feedback] = []
        key = transport.keys.goal(robot, goal_id, "feedback")
        self._sub = transport.session.declare_subscriber(key, self._on_feedback)
        transport.track(self)

    def _on_feedback(self, sample) -> None:
        # Zenoh thread: decode and store only.
        try:
            msg = decode(sample.payload.to_bytes())
            fb = Feedback.from_msg(msg)
        except Exception:
            return
        with self._cond:
            self._feedback = fb
            self.history.append(fb)
            if fb.status in EXECUTION_TERMINAL:
                self._final = msg
            self._cond.notify_all()

    @property
    def feedback(self) -> Feedback | None:
        """The newest feedback (None before the first arrives)."""
        return self._feedback

    @property
    def done(self) -> bool:
        return self._final is not None

    def shift_goal(self, goal: Pose) -> None:
        """Move the goal of the running execution; the motion bends toward it smoothly."""
        goal_values = as_pose(goal).as_array().tolist()
        self._transport.request(self._goal_key("shift"), {"goal": goal_values})

    def cancel(self) -> None:
        self._transport.request(self._goal_key("cancel"), {})

    def _goal_key(self, leaf: str) -> str:
        return self._transport.keys.goal(self.robot, self.goal_id, leaf)

    def result(self, timeout: float | None = None, *, records: bool = False) -> Result:
        """Wait for the end (at most ``timeout`` s, default: forever) and return the result."""
        deadline = None if timeout is None else time.monotonic() + timeout
        key = self._goal_key("result")
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._final is not None, 0.25)
                final = self._final
            if final is None:  # a lost feedback sample must not hang us: ask now and then
                msg = self._poll(key)
                if msg["status"] in EXECUTION_TERMINAL:
                    final = msg
            if final is not None:
                if records and not final.get("lost"):
                    final = self._transport.request(key, {"records": True}, timeout=10.0)
                self.close()
                return Result.from_msg(final)
            if deadline is not None and time.monotonic() > deadline:
                raise RequestTimeout(f"execution {self.goal_id} still running after {timeout} s")

    def _poll(self, key: str) -> dict:
        """The simulator's summary of the goal; once the simulator is gone (nothing answers for
        SIM_GONE_AFTER s, or a restarted one does not know the goal) an ABORTED end of our own
        from the last feedback, so that a dead simulator never leaves a caller waiting."""
        if not self._transport.linked():  # a query now would only wait out its timeout
            return self._unlinked()
        try:
            msg = self._transport.request(key, {})
        except (ServiceUnavailable, SkillNotFound) as exc:
            if isinstance(exc, ServiceUnavailable) and not self._transport.linked():
                return self._unlinked()
            now = time.monotonic()
            self._unlinked_since = None
            self._silent_since = self._silent_since or now
            if isinstance(exc, ServiceUnavailable) and now - self._silent_since < SIM_GONE_AFTER:
                return {"status": ExecutionStatus.EXECUTING.value}
            return self._lost(f"the simulator is gone ({exc}); the execution ended with it")
        self._silent_since = self._unlinked_since = None
        return msg

    def _unlinked(self) -> dict:
        """Our session has no router: the simulator's silence is not counted (it runs on,
        behind the same router) until the link is back, or ROUTER_GONE_AFTER has passed."""
        now = time.monotonic()
        self._unlinked_since = self._unlinked_since or now
        self._silent_since = None
        if now - self._unlinked_since < ROUTER_GONE_AFTER:
            return {"status": ExecutionStatus.EXECUTING.value}
        return self._lost(f"no link to the Zenoh router for {ROUTER_GONE_AFTER:.0f} s; the "
                          "execution's end is unknown")

    def _lost(self, reason: str) -> dict:
        fb = self._feedback
        nan = float("nan")
        pose = fb.pose.as_array().tolist() if fb else [nan] * 7
        msg = {"goal_id": self.goal_id, "status": ExecutionStatus.ABORTED.value,
               "reason": reason, "pose": pose,
               "position_error": fb.position_error if fb else nan,
               "orientation_error": fb.orientation_error if fb else nan,
               "duration": fb.time if fb else nan, "wall_time": nan, "peak_jerk_linear": nan,
               "peak_jerk_angular": nan, "model_version": fb.model_version if fb else None,
               "lost": True}
        with self._cond:
            self._final = self._final or msg
        return self._final

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._transport.untrack(self)


def state_from_msg(msg: dict) -> dict:
    """A robot state message as numpy values."""
    out = dict(msg)
    out["pose"] = Pose.from_array(msg["pose"])
    for k in ("twist", "joint_positions", "joint_velocities"):
        out[k] = np.asarray(msg[k], dtype=float)
    return out
