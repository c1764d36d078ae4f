"""SkillClient: the user's handle on the skill server (and, through it, the whole stack).

It imports no torch and no PyBullet: a robot's control PC needs only numpy, msgpack and zenoh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import zenoh

from clients.errors import InvalidRequest, ServiceUnavailable
from clients.pose import as_pose
from clients.robot import Execution, state_from_msg
from clients.teach import TeachSession
from clients.training import Progress, TrainingJob, demos_message, manifold_spec
from clients.transport import Transport, VelocityCall, check_timeout
from protocol import Keys, decode_array, encode_with_array
from protocol.config import key_prefix, mode, zenoh_config
from protocol.connect import open_session
from protocol.keys import check_name

DEFAULT_TIMEOUT = 2.0  # s, for every call unless given
MAX_CACHED_SKILLS = 256  # skill names whose velocity key and reply head a client keeps


@dataclass(frozen=True)
class SkillSummary:
    name: str
    model_version: int
    manifold: str
    ambient_dim: int


@dataclass(frozen=True)
class SkillInfo:
    """What a server says of one skill. ``attractor`` is in ambient coordinates."""

    name: str
    model_version: int
    manifold: dict
    manifold_name: str
    ambient_dim: int
    dim: int
    attractor: np.ndarray
    kind: str
    metadata: dict
    demos: int = 0  # demonstrations the server can send (`SkillClient.demonstrations`); 0: none


@dataclass(frozen=True)
class VersionedVelocity:
    """A velocity reply with the version of the model that computed it."""

    xdot: np.ndarray  # the shape of the states asked about
    model_version: int


class SkillClient:
    """Connects to the RSDS services over Zenoh.

    Use as a context manager (``with SkillClient() as c:``) or call :meth:`close`.

    Args:
        endpoint: e.g. ``"tcp/127.0.0.1:7447"``; default from the config file.
        config: path of a json5 Zenoh config; default ``$RSDS_ZENOH_CONFIG`` or the packaged one.
            In a cell (deploy/service.json5) the client authenticates as identity ``client``:
            ``$RSDS_CELL_DIR/credentials/client`` or ``$RSDS_ZENOH_USER``/``PASSWORD``.
        prefix: key prefix; default ``$RSDS_PREFIX`` or ``rsds``.
        timeout: default timeout in seconds of every call.
    """

    def __init__(self, *, endpoint: str | None = None, config: str | None = None,
                 prefix: str | None = None, timeout: float = DEFAULT_TIMEOUT):
        check_timeout(timeout)  # before a session is opened for nothing
        keys = Keys(prefix or key_prefix())
        # identity "client": its credentials in a cell (docs/services.md "Cells")
        conf = zenoh_config(role="client", endpoint=endpoint, path=config, identity="client")
        client_mode = mode(conf) == "client"  # read before the session takes the config
        session = open_session(conf, identity="client")
        self._transport = Transport(session, keys, timeout, client_mode=client_mode)
        self._request = self._transport.request
        self._velocity_calls: dict[str, VelocityCall] = {}  # skill name -> what its calls reuse

    # -- lifetime -----------------------------------------------------------------------
    def __enter__(self) -> "SkillClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close every open execution and training job, then the session."""
        self._transport.close()

    @property
    def session(self) -> zenoh.Session:
        return self._transport.session

    @property
    def keys(self) -> Keys:
        return self._transport.keys

    @property
    def timeout(self) -> float:
        """The default timeout in seconds of every call."""
        return self._transport.timeout

    # -- skills -------------------------------------------------------------------------
    def skills(self, *, timeout: float | None = None) -> list[SkillSummary]:
        """Every skill hosted by any reachable skill server (the newest version of each)."""
        replies = self._request(self.keys.skills(), {}, timeout, every=True)
        best: dict[str, SkillSummary] = {}
        for msg in replies:
            for s in msg.get("skills", []):
                item = SkillSummary(str(s["name"]), int(s["model_version"]), str(s["manifold"]),
                                    int(s["ambient_dim"]))
                if item.name not in best or item.model_version > best[item.name].model_version:
                    best[item.name] = item
        return [best[n] for n in sorted(best)]

    def info(self, name: str, *, timeout: float | None = None) -> SkillInfo:
        msg = self._request(self.keys.info(_skill_name(name)), {}, timeout)
        return SkillInfo(
            name=msg["skill"], model_version=int(msg["model_version"]), manifold=msg["manifold"],
            manifold_name=msg["manifold_name"], ambient_dim=int(msg["ambient_dim"]),
            dim=int(msg["dim"]),
            attractor=decode_array(msg["attractor"], "attractor").copy(), kind=msg["kind"],
            metadata=dict(msg.get("metadata", {})), demos=int(msg.get("demos", 0)),
        )

    def demonstrations(self, name: str, *, timeout: float | None = None) -> list[np.ndarray]:
        """The positions (T_i, n) of a skill's demonstrations, thinned for drawing, in the
        skill's frame. `SkillNotFound` when the server does not know them (``info(name).demos``
        is 0); `ServiceUnavailable` from a server older than the ``demos`` key."""
        msg = self._request(self.keys.demos(_skill_name(name)), {}, timeout)
        return [decode_array(d, f"demos[{i}]").copy() for i, d in enumerate(msg["demos"])]

    def velocity(self, name: str, x, *, timeout: float | None = None) -> np.ndarray:
        """Desired velocity of skill ``name`` at state(s) ``x``.

        x: (n,) or (N, n) array of ambient coordinates (for a pose: metres and a unit
        quaternion (x, y, z, w)). Returns an array of the same shape.
        """
        return self.velocity_with_version(name, x, timeout=timeout).xdot

    def velocity_with_version(self, name: str, x, *,
                              timeout: float | None = None) -> VersionedVelocity:
        """Like :meth:`velocity`, with the version of the model that computed it (one query)."""
        call = self._velocity_calls.get(name) if isinstance(name, str) else None
        if call is None:  # the name is checked once: this call may run at 1 kHz
            call = VelocityCall(self.keys.velocity(_skill_name(name)))
            if len(self._velocity_calls) < MAX_CACHED_SKILLS:
                self._velocity_calls[name] = call
        states = _as_states(x)
        payload = encode_with_array({}, "x", states)
        reply = self._transport.ask(self._transport.querier(call.key, timeout), payload)
        xdot, version = call.read(reply, states.shape)
        return VersionedVelocity(xdot.reshape(np.shape(x)) if np.ndim(x) == 1 else xdot, version)

    # -- robot ----------------------------------------------------------------------------
    def execute(self, skill: str, goal, *, timeout: float = 30.0, robot: str = "panda",
                position_tolerance: float = 0.01, orientation_tolerance: float = np.radians(2.0),
                clock: str | None = None) -> Execution:
        """Execute ``skill`` toward ``goal`` (a :class:`Pose` or 7 values) on ``robot``.

        timeout: seconds of execution before it ends ABORTED. Tolerances in m and rad.
        clock: ``"realtime"`` or ``"lockstep"`` (default: the simulator's). A running
        execution on the same robot is preempted (it ends CANCELED).
        """
        pose = as_pose(goal)
        msg = {"skill": _skill_name(skill), "goal": pose.as_array().tolist(),
               "timeout": float(timeout), "position_tolerance": float(position_tolerance),
               "orientation_tolerance": float(orientation_tolerance)}
        if clock is not None:
            msg["clock"] = clock
        reply = self._request(self._robot_key(robot, "execute"), msg)
        return Execution(self._transport, robot, reply["goal_id"], skill)

    def perturb(self, force, torque=(0.0, 0.0, 0.0), duration: float = 0.2, *,
                robot: str = "panda") -> None:
        """Push the hand with a world-frame force (N) and torque (Nm) for ``duration`` s."""
        self._request(self._robot_key(robot, "perturb"),
                      {"force": _floats(force, 3, "force"), "torque": _floats(torque, 3, "torque"),
                       "duration": float(duration)})

    def state(self, *, robot: str = "panda") -> dict:
        """The robot's newest state: pose (Pose), twist (6,), joint positions and velocities,
        time."""
        return state_from_msg(self._request(self._robot_key(robot, "state"), {}))

    def reset(self, joints=None, *, robot: str = "panda") -> dict:
        """Home posture (or ``joints``, 7 values in rad); a running execution is canceled."""
        msg = {} if joints is None else {"joints": _floats(joints, 7, "joints")}
        reply = self._request(self._robot_key(robot, "reset"), msg, timeout=10.0)
        return state_from_msg(reply)

    def camera(self, width: int = 320, height: int = 240, *, robot: str = "panda") -> np.ndarray:
        """An RGB snapshot (height, width, 3) uint8 of the simulated scene."""
        msg = self._request(self._robot_key(robot, "camera"),
                            {"width": int(width), "height": int(height)}, timeout=10.0)
        return decode_array(msg["image"], "image").copy()

    def teach(self, *, robot: str = "panda", rate_hz: float = 10.0, task: str = "",
              clock: str | None = None) -> TeachSession:
        """Start a teach session: the robot goes compliant (hand guiding) and its measured
        tool pose is recorded at `rate_hz` (1-100) Hz. See clients/teach.py."""
        msg = {"rate_hz": float(rate_hz), "task": str(task)}
        if clock is not None:
            msg["clock"] = clock
        reply = self._request(self._robot_key(robot, "teach"), msg, timeout=10.0)
        return TeachSession(self._transport, robot, reply["teach_id"], float(reply["rate_hz"]))

    def _robot_key(self, robot: str, leaf: str) -> str:
        return self.keys.robot(_robot_name(robot), leaf)

    # -- training -------------------------------------------------------------------------
    def train(self, name: str, demos, *, manifold, timeout: float = 30.0,
              **settings) -> TrainingJob:
        """Submit a training job for skill ``name`` to the trainer; returns a TrainingJob.

        demos: a list of (positions (T, n), velocities (T, n)) pairs in ambient coordinates
        (for a pose: metres and unit quaternions (x, y, z, w); velocities per second), all
        ending at one goal; or recordings without velocities: `Demonstration`s from
        `teach`, (positions, times (T,)) pairs or {positions, rate_hz} maps, which the
        trainer preprocesses (skills/preprocess.py).
        manifold: a spec dict, ``"S2"``, ``"R3xS3"``, ... settings: the
        trainer's whitelist (docs/trainer.md), e.g. ``epochs=500, lr=1e-3, subsample=10``.
        Invalid demonstrations or settings raise InvalidRequest with the reason; a full
        queue raises ServiceUnavailable. When the job succeeds the skill servers host the
        new version (``job.result()`` returns it).
        """
        msg = {"skill": _skill_name(name), "manifold": manifold_spec(manifold),
               "demos": demos_message(demos), "settings": settings}
        reply = self._request(self.keys.train(), msg, timeout)
        first = Progress(reply["job"], str(reply["status"]), 0, int(reply["settings"]["epochs"]),
                         None, None, f"queued at position {reply.get('position', 0)}")
        return TrainingJob(self._transport, reply["job"], reply["skill"], reply["trainer"], first)

    def job(self, job: str, *, timeout: float | None = None) -> Progress:
        """The newest progress of a training job, by id (e.g. one submitted elsewhere)."""
        try:
            key = self.keys.train_progress(job)
        except ValueError as exc:
            raise InvalidRequest(str(exc)) from None
        return Progress.from_msg(self._request(key, {}, timeout))

    # -- services -----------------------------------------------------------------------
    def services(self, *, timeout: float | None = None) -> dict[str, list[str]]:
        """Live services by name (from their liveliness tokens): {service: [instance, ...]}."""
        out: dict[str, list[str]] = {}
        timeout = self._transport.timeout_or_default(timeout)
        for reply in self.session.liveliness().get(self.keys.alive_any(), timeout=timeout):
            if reply.ok is None:
                continue
            key = str(reply.ok.key_expr)  # <prefix>/alive/<service>/<instance>
            out.setdefault(self.keys.name_at(key, 1), []).append(self.keys.name_at(key, 2))
        return out

    def wait_for(self, *services: str, timeout: float = 30.0) -> None:
        """Block until every named service (default: the skill server) is alive."""
        wanted = services or ("skill_server",)
        deadline = time.monotonic() + timeout
        while True:
            alive = self.services(timeout=min(1.0, self.timeout))
            missing = [s for s in wanted if s not in alive]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise ServiceUnavailable(f"not alive after {timeout:.0f} s: {', '.join(missing)}")
            time.sleep(0.1)


def _checked_name(kind: str, name: str) -> str:
    try:
        return check_name(kind, name)
    except ValueError as exc:
        raise InvalidRequest(str(exc)) from None


def _skill_name(name: str) -> str:
    return _checked_name("skill", name)


def _robot_name(name: str) -> str:
    return _checked_name("robot", name)


def _floats(values, n: int, what: str) -> list[float]:
    try:
        a = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidRequest(f"{what} must be {n} numbers") from None
    if a.shape != (n,) or not np.isfinite(a).all():
        raise InvalidRequest(f"{what} must be {n} finite numbers, "
                             f"got {np.asarray(values).tolist()!r}")
    return a.tolist()


def _as_states(x) -> np.ndarray:
    if type(x) is np.ndarray and x.dtype == np.float64 and x.flags.c_contiguous and \
            0 < x.ndim <= 2:  # the 1 kHz caller's array: no conversion, no copy
        return x.reshape(1, -1) if x.ndim == 1 else x
    try:
        states = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidRequest(f"states must be numeric: {exc}") from None
    if states.ndim == 1:
        states = states[None, :]
    if states.ndim != 2:
        raise InvalidRequest(f"states must have shape (n,) or (N, n), got {states.shape}")
    return np.ascontiguousarray(states)
