"""Live views of the cell for people and dashboards: the services' telemetry and liveliness
(`TelemetryFeed`), and a robot's state and the feedback of its goals (`RobotFeed`).

Both subscribe over the client's session; the Zenoh callbacks only decode and store, so
reading the newest values is a dictionary look-up. They survive a service restart: the
subscriptions stay, a service that goes away is marked gone (its liveliness token is
undeclared) and comes back with its next frame.

    with SkillClient() as client, TelemetryFeed(client) as feed:
        for view in feed.services():       # ServiceView(service, instance, alive, age_s, frame)
            print(view.service, view.alive, view.frame.get("tick_rate_hz"))
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import zenoh

from clients.pose import Pose
from clients.robot import state_from_msg
from protocol import decode
from protocol.telemetry import parse_frame

MAX_INSTANCES = 64  # services remembered (a restarted service is a new instance)
MAX_GOALS = 32  # goals whose newest feedback a RobotFeed keeps
GONE_AFTER_S = 3.5  # s without a frame: an instance counts as gone even if its token lingers


@dataclass(frozen=True)
class ServiceView:
    """One service instance as the feed last heard of it."""

    service: str
    instance: str
    alive: bool  # its liveliness token is declared and a frame came within GONE_AFTER_S
    age_s: float | None  # s since its newest frame (None: no frame yet)
    frame: dict = field(default_factory=dict, repr=False)  # protocol/telemetry.py


class _Feed:
    """Subscribers on a client's session, closed with the feed or with the client."""

    def __init__(self, client):
        self._transport = client._transport  # package-level: the feed is closed with the client
        self._keys = client.keys
        self._lock = threading.Lock()
        self._subs: list = []
        self._transport.track(self)

    def _subscribe(self, key: str, callback, *, liveliness: bool = False) -> None:
        session = self._transport.session
        if liveliness:
            sub = session.liveliness().declare_subscriber(key, callback, history=True)
        else:
            sub = session.declare_subscriber(key, callback)
        self._subs.append(sub)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        subs, self._subs = self._subs, []
        for sub in subs:
            try:
                sub.undeclare()
            except Exception:  # the session may be closing already
                pass
        self._transport.untrack(self)


class TelemetryFeed(_Feed):
    """The newest telemetry frame of every service instance, and whether it is alive."""

    def __init__(self, client):
        super().__init__(client)
        self._frames: dict[tuple[str, str], tuple[float, dict]] = {}
        self._alive: set[tuple[str, str]] = set()
        self.rejected = 0  # frames that did not parse (a newer or broken publisher)
        self._subscribe(self._keys.telemetry_any(), self._on_frame)
        self._subscribe(self._keys.alive_any(), self._on_token, liveliness=True)

    def _on_frame(self, sample: zenoh.Sample) -> None:
        try:
            frame = parse_frame(sample.payload.to_bytes())
        except ValueError:
            self.rejected += 1
            return
        key = (frame["service"], frame["instance"])
        with self._lock:
            if key in self._frames or len(self._frames) < MAX_INSTANCES:
                self._frames[key] = (time.monotonic(), frame)
            self._alive.add(key)

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)  # <prefix>/alive/<service>/<instance>
        name = (self._keys.name_at(key, 1), self._keys.name_at(key, 2))
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(name)
            else:
                self._alive.discard(name)

    def services(self) -> list[ServiceView]:
        """Every instance heard of (alive ones first, then by service name)."""
        now = time.monotonic()
        with self._lock:
            keys = set(self._frames) | self._alive
            views = []
            for key in keys:
                received, frame = self._frames.get(key, (None, {}))
                age = None if received is None else now - received
                alive = key in self._alive and (age is None or age < GONE_AFTER_S)
                views.append(ServiceView(key[0], key[1], alive, age, frame))
        return sorted(views, key=lambda v: (not v.alive, v.service, v.age_s or 0.0))

    def latest(self, service: str) -> ServiceView | None:
        """The alive instance of ``service`` with the newest frame, else its newest view."""
        views = [v for v in self.services() if v.service == service]
        return views[0] if views else None

    def wait(self, *services: str, timeout: float = 10.0) -> bool:
        """Block until a frame of each named service has come (True) or ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            have = {v.service for v in self.services() if v.frame and v.alive}
            if all(s in have for s in services):
                return True
            time.sleep(0.05)
        return False


class RobotFeed(_Feed):
    """A robot's newest state (as `SkillClient.state` returns it) and its goals' feedback."""

    def __init__(self, client, robot: str = "panda"):
        super().__init__(client)
        self.robot = robot
        self._state: dict | None = None
        self._state_at: float | None = None
        self._feedback: dict[str, dict] = {}
        self._subscribe(self._keys.robot(robot, "state"), self._on_state)
        self._subscribe(self._keys.goal_any(robot, "feedback"), self._on_feedback)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = state_from_msg(decode(sample.payload.to_bytes()))
        except Exception:  # a bad sample is a missing one
            return
        self._state, self._state_at = state, time.monotonic()

    def _on_feedback(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), required=("goal_id", "status", "goal"))
            msg["goal"] = Pose.from_array(msg["goal"])
        except Exception:
            return
        with self._lock:
            self._feedback.pop(msg["goal_id"], None)
            self._feedback[msg["goal_id"]] = msg  # the newest goals last
            while len(self._feedback) > MAX_GOALS:
                self._feedback.pop(next(iter(self._feedback)))

    def state(self, max_age: float | None = None) -> dict | None:
        """The newest state, or None (none yet, or older than ``max_age`` s)."""
        if self._state is None or (max_age is not None
                                   and time.monotonic() - self._state_at > max_age):
            return None
        return self._state

    def feedback(self, goal_id: str) -> dict | None:
        """The newest feedback message of a goal (its ``goal`` as a Pose), or None."""
        with self._lock:
            return self._feedback.get(goal_id)

    def feedbacks(self) -> list[dict]:
        """The newest feedback message of each goal heard of (at most MAX_GOALS), oldest
        goal first."""
        with self._lock:
            return list(self._feedback.values())

    def wait(self, predicate, timeout: float = 10.0, what: str = "condition"):
        """Poll ``predicate(feed)`` until it returns a true value (returned), or TimeoutError."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate(self)
            if value:
                return value
            time.sleep(0.02)
        raise TimeoutError(f"{what} not seen within {timeout} s")
