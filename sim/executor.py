"""One skill execution toward a goal pose, on a `Robot`, asking a `VelocitySource` each tick.

Each query tick the executor takes the **measured** tool pose x = (p, q), moves it into the
skill's frame (the goal shift), asks the source for the skill's velocity there, maps the answer
back, converts it to a twist and hands it to Ruckig as the target twist:

    skill attractor x* = (p*, q*), goal g = (pg, qg), r = q* ⊗ qg^*
    p' = p - pg + p*                 q' = r ⊗ q, flipped onto q*'s hemisphere (sign s = ±1)
    (v', qdot') = source(p', q')
    v = v'                           qdot = r^* ⊗ (s qdot')
    twist = (v, 2 vec(qdot ⊗ q^*))

Left multiplication by r is an isometry of S^3 that carries qg to q*, so the skill's
stability carries over to the goal. A push therefore leads to a new path from where the
robot is (the reference follows the measured pose, see `Robot`), not a snap back.

Clocks (`Clock`):
  LOCKSTEP  each query blocks until its answer arrives (`poll(timeout)`), then the tick runs:
            simulation time advances only with answers, and a run is reproducible.
  REALTIME  ticks are paced at 1 kHz wall time; queries are asynchronous (at most one in
            flight, re-sent when older than `stale_after_s`). A late answer keeps the last
            target twist; when no answer has arrived for `stale_after_s` (50 ms) the target
            twist becomes zero, Ruckig brakes within its limits and the robot holds. When
            answers return the execution goes on; after `abort_after_s` (1 s) without any,
            it ends ABORTED ("velocity source silent ...").

Threading: `step()`/`run()` belong to the control thread (they call PyBullet); `shift_goal`,
`cancel` and `feedback` may be called from any thread.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from . import quaternion as quat
from .clock import Pacer
from .robot import Robot
from .source import VelocitySource

__all__ = ["Executor", "ExecutionStatus", "ExecutorOptions", "Clock", "Workspace", "Feedback",
           "Records", "validate_goal"]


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
class Workspace:
    """Goal positions the executor accepts (world frame, m): a spherical shell around the
    Panda's shoulder (joint 2, 0.333 m above the base) inside its reach, above a floor.
    """

    center: tuple[float, float, float] = (0.0, 0.0, 0.333)
    min_radius: float = 0.25  # m, keeps goals off the base column
    max_radius: float = 0.80  # m, the Panda reaches 0.855 m
    min_z: float = 0.05  # m, above the floor

    def explain(self, position: np.ndarray) -> str | None:
        """None if `position` (3,) m is inside, else the reason."""
        r = float(np.linalg.norm(np.asarray(position) - self.center))
        if r > self.max_radius:
            return f"{r:.3f} m from the shoulder, beyond the reach of {self.max_radius} m"
        if r < self.min_radius:
            return f"{r:.3f} m from the shoulder, closer than {self.min_radius} m"
        if position[2] < self.min_z:
            return f"z = {position[2]:.3f} m, below the floor limit {self.min_z} m"
        return None


_UNIT_ATOL = 1e-3  # |‖q‖ - 1| accepted for a goal quaternion


def validate_goal(pose, workspace: Workspace | None = None, what: str = "goal") -> np.ndarray:
    """The pose as a (7,) float array with a normalised quaternion, or ValueError with the reason.

    Checks: 7 values, all finite, unit quaternion (|‖q‖ - 1| <= 1e-3), position in `workspace`.
    """
    x = np.asarray(pose, dtype=float)
    if x.shape != (7,):
        raise ValueError(f"{what} must be 7 values (px, py, pz, qx, qy, qz, qw), "
                         f"got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what} contains NaN or infinite values: {x.tolist()}")
    n = float(np.linalg.norm(x[3:]))
    if abs(n - 1.0) > _UNIT_ATOL:
        raise ValueError(f"{what} orientation is not a unit quaternion (norm {n:.6g})")
    if workspace is not None:
        why = workspace.explain(x[:3])
        if why is not None:
            raise ValueError(f"{what} position {x[:3].tolist()} is outside the workspace: {why}")
    x[3:] /= n
    return x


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


class _Recorder:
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


class Executor:
    """Runs one skill execution toward `goal` (7,) on `robot`.

    attractor (7,): the skill's trained attractor x* in its own frame. The goal is validated
    (ValueError with the reason). The status starts ACCEPTED and becomes EXECUTING on the
    first `step()`. The robot is not reset: the execution starts where the robot is.
    """

    def __init__(self, robot: Robot, source: VelocitySource, goal, attractor, *,
                 options: ExecutorOptions = ExecutorOptions(), pacer: Pacer | None = None) -> None:
        self.robot = robot
        self.source = source
        self.options = options
        self._attractor = validate_goal(attractor, None, "attractor")
        self._goal = validate_goal(goal, options.workspace)
        self._set_transform(self._goal)
        dt = robot.time_step
        self._query_every = max(1, int(round(options.query_period_s / dt)))
        self._lock = threading.Lock()
        self._pending_goal: np.ndarray | None = None
        self._cancel_requested = False
        self.status = ExecutionStatus.ACCEPTED
        self.reason = ""
        self.ticks = 0
        self._t0_sim = robot.sim.time
        self._target = np.zeros(6)
        self._in_flight = False  # LOCKSTEP: a query whose answer the next step waits for
        self._last_answer_wall: float | None = None
        self._query_sent_wall: float | None = None
        self._answers = 0
        # REALTIME pacing; pass the service's own Pacer to keep one schedule across executions.
        self._own_pacer = pacer is None
        self.pacer = pacer if pacer is not None else Pacer(robot.time_step)
        self._recorder = _Recorder() if options.record else None
        self._peak_jerk = np.zeros(2)
        self._feedback = self._make_feedback()

    # -- thread-safe controls -----------------------------------------------------------------

    def shift_goal(self, goal) -> None:
        """Change the goal during the run (validated here, applied at the next tick).

        The target twist may jump; the reference stays smooth since Ruckig limits the jerk.
        """
        g = validate_goal(goal, self.options.workspace)
        with self._lock:
            self._pending_goal = g

    def cancel(self) -> None:
        """End the execution CANCELED at the next tick. The robot then holds (brakes)."""
        with self._lock:
            self._cancel_requested = True

    def feedback(self) -> Feedback:
        with self._lock:
            return self._feedback

    @property
    def goal(self) -> np.ndarray:
        return self._goal.copy()

    # -- results ------------------------------------------------------------------------------

    def records(self) -> Records:
        """Per-tick records (empty arrays if `options.record` is False)."""
        if self._recorder is None:
            return _Recorder(0).records()
        return self._recorder.records()

    @property
    def peak_jerk(self) -> tuple[float, float]:
        """Largest commanded jerk norms so far: (linear m/s^3, angular rad/s^3)."""
        return float(self._peak_jerk[0]), float(self._peak_jerk[1])

    @property
    def overruns(self) -> int:
        """REALTIME: ticks that began more than one period late (of the pacer's life)."""
        return self.pacer.overruns

    @property
    def answers(self) -> int:
        """Answers received from the velocity source."""
        return self._answers

    # -- the loop -----------------------------------------------------------------------------

    def run(self) -> ExecutionStatus:
        """Step until a terminal status; return it."""
        while not self.status.terminal:
            self.step()
        return self.status

    def step(self) -> ExecutionStatus:
        """One control tick (1 ms of simulation). In REALTIME also waits for the tick's slot."""
        if self.status.terminal:
            return self.status
        opts = self.options
        realtime = opts.clock is Clock.REALTIME
        now = time.monotonic()
        if self.status is ExecutionStatus.ACCEPTED:
            self.status = ExecutionStatus.EXECUTING
            self._t0_sim = self.robot.sim.time  # execution time counts from the first tick
            self._last_answer_wall = now
            if realtime and self._own_pacer:
                self.pacer.start()
        with self._lock:
            goal, self._pending_goal = self._pending_goal, None
            cancel = self._cancel_requested
        if cancel:
            return self._finish(ExecutionStatus.CANCELED, "canceled on request")
        if goal is not None:
            self._goal = goal
            self._set_transform(goal)

        robot = self.robot
        state = robot.state
        p, q = state.tool_position, state.tool_orientation
        if realtime:
            if not self._realtime_query(p, q, now):
                return self.status
        elif self.ticks % self._query_every == 0:
            if opts.pipeline and self._in_flight:  # the answer to the previous query tick's state
                if not self._lockstep_answer():
                    return self.status
            self.source.submit(self._to_skill(p, q))
            self._in_flight = True
            if not opts.pipeline and not self._lockstep_answer():
                return self.status

        status = robot.tick(self._target)
        self.ticks += 1
        ref = robot.reference
        if not status.ok:
            return self._finish(ExecutionStatus.ABORTED, f"reference generator: {status.name} "
                                f"{ref.message}".strip())
        jerk = ref.jerk
        jl = math.sqrt(jerk[0] ** 2 + jerk[1] ** 2 + jerk[2] ** 2)
        ja = math.sqrt(jerk[3] ** 2 + jerk[4] ** 2 + jerk[5] ** 2)
        if jl > self._peak_jerk[0]:
            self._peak_jerk[0] = jl
        if ja > self._peak_jerk[1]:
            self._peak_jerk[1] = ja
        state = robot.state
        t = state.time - self._t0_sim
        if self._recorder is not None:
            self._recorder.add(t, state.tool_position, state.tool_orientation, ref.position,
                               ref.orientation, ref.twist, ref.target, jerk)
        self._check_end(state, t)
        if realtime:
            self.pacer.wait()
        return self.status

    # -- internals ----------------------------------------------------------------------------

    def _lockstep_answer(self) -> bool:
        """Wait for the answer of the query in flight and take it; False if the run ended."""
        self._in_flight = False
        answer = self.source.poll(self.options.lockstep_answer_timeout_s)
        if answer is None:
            self._finish(ExecutionStatus.ABORTED,
                         f"no velocity answer within {self.options.lockstep_answer_timeout_s} s")
            return False
        return self._accept(answer)

    def _set_transform(self, goal: np.ndarray) -> None:
        q_star = self._attractor[3:]
        self._r = quat.multiply(q_star, quat.conjugate(goal[3:]))
        self._offset = self._attractor[:3] - goal[:3]

    def _to_skill(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        qs = quat.multiply(self._r, q)
        sign = -1.0 if qs @ self._attractor[3:] < 0.0 else 1.0
        # the answer is converted back at the state, and with the transform, it was asked for
        # (a goal shift may come between a query and its answer)
        self._conversion = (quat.conjugate(self._r), sign, q.copy())
        return np.concatenate((p + self._offset, sign * qs))

    def _accept(self, answer: np.ndarray) -> bool:
        """Turn a skill-frame velocity (7,) into the target twist; False (ABORTED) if malformed."""
        a = np.asarray(answer, dtype=float)
        if a.shape != (7,) or not np.all(np.isfinite(a)):
            self._finish(ExecutionStatus.ABORTED,
                         f"velocity source answered an invalid velocity (shape {a.shape}, "
                         f"finite {bool(np.all(np.isfinite(a)))})")
            return False
        r_conj, sign, query_q = self._conversion
        qdot = quat.multiply(r_conj, sign * a[3:])
        omega = quat.angular_velocity_from_qdot(query_q, qdot)
        self._target = np.concatenate((a[:3], omega))
        self._answers += 1
        return True

    def _realtime_query(self, p: np.ndarray, q: np.ndarray, now: float) -> bool:
        opts = self.options
        answer = self.source.poll(0.0)
        if answer is not None:
            self._query_sent_wall = None
            self._last_answer_wall = now
            if not self._accept(answer):
                return False
        silent = now - self._last_answer_wall
        if silent > opts.abort_after_s:
            self._finish(ExecutionStatus.ABORTED,
                         f"velocity source silent for {silent:.3f} s (> {opts.abort_after_s} s)")
            return False
        if silent > opts.stale_after_s:
            self._target = np.zeros(6)  # brake within Ruckig's limits and hold
        if self.ticks % self._query_every == 0:
            sent = self._query_sent_wall
            if sent is None or now - sent > opts.stale_after_s:
                self.source.submit(self._to_skill(p, q))
                self._query_sent_wall = now
        return True

    def _errors(self, state) -> tuple[float, float]:
        g = self._goal
        dp = state.tool_position - g[:3]
        return math.sqrt(dp @ dp), float(quat.angle_between(state.tool_orientation, g[3:]))

    def _check_end(self, state, t: float) -> None:
        opts = self.options
        ep, eo = self._errors(state)
        tw = state.tool_twist
        if (ep < opts.position_tolerance and eo < opts.orientation_tolerance
                and math.sqrt(tw[:3] @ tw[:3]) < opts.rest_linear_speed
                and math.sqrt(tw[3:] @ tw[3:]) < opts.rest_angular_speed):
            self._finish(ExecutionStatus.SUCCEEDED,
                         f"converged: {ep * 1e3:.2f} mm, {math.degrees(eo):.2f} deg")
        elif t > opts.timeout_s:
            self._finish(ExecutionStatus.ABORTED, f"timeout after {opts.timeout_s} s; "
                         f"{ep * 1e3:.1f} mm, {math.degrees(eo):.2f} deg from the goal")
        elif self.ticks % 50 == 0:  # feedback at 20 Hz of simulation time
            fb = self._make_feedback(state, ep, eo)
            with self._lock:
                self._feedback = fb

    def _make_feedback(self, state=None, ep=None, eo=None) -> Feedback:
        state = state or self.robot.state
        if ep is None:
            ep, eo = self._errors(state)
        return Feedback(self.status, state.time - self._t0_sim, state.pose, ep, eo,
                        self._goal.copy(), self.reason)

    def _finish(self, status: ExecutionStatus, reason: str) -> ExecutionStatus:
        self.status = status
        self.reason = reason
        fb = self._make_feedback()
        with self._lock:
            self._feedback = fb
        return status
