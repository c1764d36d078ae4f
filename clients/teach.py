"""Teaching by hand guiding in the simulator: a teach session records one demonstration.

    with client.teach(robot="panda", rate_hz=10, task="grasp") as rec:
        rec.guide(pose)                                  # the hand pulls toward one pose
        rec.guide_along(poses, speed=0.1)                # or along waypoints, as a hand does
        demo = rec.demonstration()                       # stops; the recorded tool poses
    job = client.train("grasp", [demo, ...], manifold="R3xS3")

What is recorded is the robot's measured tool pose at `rate_hz` of simulation time, not the
guide. Leaving the block without `demonstration()` stops the session too (cancels it on an
exception). Imports no torch and no PyBullet.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from clients.errors import InvalidRequest, RequestTimeout
from clients.pose import UNIT_ATOL, as_pose
from clients.transport import Transport
from protocol import decode_array, encode_array

GUIDE_POLL_PERIOD = 0.02  # s between "has the guide path played?" questions


@dataclass(frozen=True)
class Demonstration:
    """One recorded demonstration: times (T,) s from its first sample and poses (T, 7)
    (metres, unit quaternion (x, y, z, w)), with what it was recorded with."""

    times: np.ndarray
    poses: np.ndarray
    rate_hz: float
    robot: str
    task: str = ""
    started: str = ""  # ISO 8601 UTC
    metadata: dict = field(default_factory=dict)

    @classmethod
    def from_msg(cls, msg: dict) -> "Demonstration":
        return cls(decode_array(msg["times"], "times").copy(),
                   decode_array(msg["poses"], "poses").copy(), float(msg["rate_hz"]),
                   str(msg["robot"]), str(msg.get("task", "")), str(msg.get("started", "")),
                   {"teach_id": msg.get("teach_id"), "samples": msg.get("samples")})


class TeachSession:
    """A recording in progress on a robot. Made by `SkillClient.teach`."""

    def __init__(self, transport: Transport, robot: str, teach_id: str, rate_hz: float):
        self._transport = transport
        self.robot = robot
        self.id = teach_id
        self.rate_hz = rate_hz
        self._demonstration: Demonstration | None = None
        self._ended = False

    def __enter__(self) -> "TeachSession":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self._ended:
            return
        if exc_type is None:
            self.demonstration()
        else:
            self.cancel()

    def _key(self, leaf: str) -> str:
        return self._transport.keys.teach(self.robot, self.id, leaf)

    # -- guiding ------------------------------------------------------------------------------
    def guide(self, pose, *, hold: float = 1.0, wait: bool = True) -> None:
        """Pull the hand toward `pose` (a Pose or 7 values) and keep pulling; with `wait`,
        return after `hold` s of simulation time."""
        p = as_pose(pose).as_array()
        times = np.array([0.0, float(hold)]) if hold > 0 else np.zeros(1)
        self._play(np.vstack([p] * len(times)), {"times": encode_array(times)}, wait)

    def guide_along(self, poses, *, speed: float = 0.1, angular_speed: float = 0.5,
                    settle: float = 0.5, times=None, wait: bool = True) -> float:
        """Guide the hand along waypoints (N, 7): each leg at most `speed` m/s and
        `angular_speed` rad/s, starting and stopping smoothly as a hand does, then held
        `settle` s at the last one; or at your own `times` (N,) s. Returns the duration."""
        w = _poses(poses)
        if times is None:
            if not (speed > 0 and angular_speed > 0 and settle >= 0):
                raise InvalidRequest("speed and angular_speed must be > 0, settle >= 0")
            timing = {"speed": float(speed), "angular_speed": float(angular_speed),
                      "settle": float(settle)}
        else:
            timing = {"times": encode_array(np.asarray(times, dtype=float).reshape(-1))}
        return self._play(w, timing, wait)

    def _play(self, poses: np.ndarray, timing: dict, wait: bool) -> float:
        """Send a guide: the poses with ``timing``, either their times or the speeds at which
        the simulator moves through them (``sim.path_through``)."""
        reply = self._transport.request(self._transport.keys.robot(self.robot, "guide"),
                                        {"teach_id": self.id, "poses": encode_array(poses),
                                         **timing})
        duration = float(reply["duration"])
        if wait:
            self.wait_guide(timeout=max(10.0, 5 * duration + 10.0))
        return duration

    def wait_guide(self, timeout: float = 60.0) -> None:
        """Block until the current guide path has played (simulation time)."""
        deadline = time.monotonic() + timeout
        while True:
            status = self.status()
            if status.get("guide_remaining_s", 0.0) <= 0.0:
                return
            if time.monotonic() > deadline:
                raise RequestTimeout(f"the guide path did not finish within {timeout:.0f} s")
            time.sleep(GUIDE_POLL_PERIOD)

    # -- the recording --------------------------------------------------------------------------
    def status(self) -> dict:
        """The session now: status, samples, guide_remaining_s (or the final result)."""
        return self._transport.request(self._key("result"), {})

    def demonstration(self) -> Demonstration:
        """Stop recording (if still recording) and return the demonstration."""
        if self._demonstration is None:
            reply = self._transport.request(self._key("stop"), {}, timeout=10.0)
            self._ended = True
            self._demonstration = Demonstration.from_msg(reply)
        return self._demonstration

    def cancel(self) -> None:
        """End the session without a demonstration."""
        if not self._ended:
            self._ended = True
            self._transport.request(self._key("cancel"), {}, timeout=10.0)


def _poses(poses) -> np.ndarray:
    try:
        w = np.asarray(poses, dtype=float)
    except (TypeError, ValueError):
        raise InvalidRequest("poses must be numbers, 7 per pose") from None
    w = w.reshape(1, -1) if w.ndim == 1 else w
    if w.ndim != 2 or w.shape[1] != 7 or not np.isfinite(w).all():
        raise InvalidRequest(f"poses must be finite, 7 per pose, got shape {list(w.shape)}")
    norms = np.linalg.norm(w[:, 3:], axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > UNIT_ATOL)
    if len(bad):
        raise InvalidRequest(f"poses[{bad[0]}] orientation is not a unit quaternion "
                             f"(norm {norms[bad[0]]:.6g})")
    return w
