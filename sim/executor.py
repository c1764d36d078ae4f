"""One skill execution toward a goal pose, on a `Robot`, asking a `VelocitySource` each tick.

Each query tick the executor takes the **measured** tool pose x = (p, q), moves it into the
skill's frame (the goal shift, `GoalFrame` in goal_frame.py), asks the source for the skill's
velocity there, maps the answer back to a twist and hands it to Ruckig as the target twist.
A push therefore leads to a new path from where the robot is (the reference follows the
measured pose, see `Robot`), not a snap back. Goal checks: goal.py; records: records.py.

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

import collections
import math
import threading
import time

import numpy as np

from .clock import Pacer
from .execution import Clock, ExecutionStatus, ExecutorOptions, Feedback
from .goal import goal_errors, validate_goal
from .goal_frame import GoalFrame, SkillQuery
from .records import PeakJerk, Recorder, Records
from .robot import Robot
from .source import VelocitySource

__all__ = ["Executor"]

_DEFAULT_OPTIONS = ExecutorOptions()  # frozen, so one instance serves every default


class Executor:
    """Runs one skill execution toward `goal` (7,) on `robot`.

    attractor (7,): the skill's trained attractor x* in its own frame. The goal is validated
    (ValueError with the reason). The status starts ACCEPTED and becomes EXECUTING on the
    first `step()`. The robot is not reset: the execution starts where the robot is.
    """

    def __init__(self, robot: Robot, source: VelocitySource, goal, attractor, *,
                 options: ExecutorOptions = _DEFAULT_OPTIONS, pacer: Pacer | None = None) -> None:
        self.robot = robot
        self.source = source
        self.options = options
        self._frame = GoalFrame(validate_goal(attractor, None, "attractor"),
                                validate_goal(goal, options.workspace))
        self._realtime = options.clock is Clock.REALTIME
        if options.pipeline and options.pipeline_depth > 1 and not hasattr(source, "poll_next"):
            raise ValueError(f"pipeline_depth {options.pipeline_depth} needs a source that "
                             "answers in order (poll_next); this one keeps only the newest")
        self._query_every = max(1, int(round(options.query_period_s / robot.time_step)))
        self._lock = threading.Lock()
        self._pending_goal: np.ndarray | None = None
        self._cancel_requested = False
        self.status = ExecutionStatus.ACCEPTED
        self.reason = ""
        self.ticks = 0
        self._t0_sim = robot.sim.time
        self._target = np.zeros(6)
        self._asked: SkillQuery | None = None  # the latest query sent; its answer converts back
        self._asked_frame: GoalFrame | None = None  # the frame _asked was asked in
        # LOCKSTEP: the queries whose answers later steps wait for, oldest first
        self._in_flight: collections.deque[SkillQuery] = collections.deque()
        self._last_answer_wall: float | None = None
        self._query_sent_wall: float | None = None
        self._answers = 0
        # REALTIME pacing; pass the service's own Pacer to keep one schedule across executions.
        self._own_pacer = pacer is None
        self.pacer = pacer if pacer is not None else Pacer(robot.time_step)
        self._recorder = Recorder() if options.record else None
        self._peak_jerk = PeakJerk()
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
        return self._frame.goal.copy()

    # -- results ------------------------------------------------------------------------------

    def records(self) -> Records:
        """Per-tick records (empty arrays if `options.record` is False)."""
        return (self._recorder or Recorder(0)).records()

    def release_records(self) -> Records:
        """The records, which the executor then forgets (empty from now on): an ended
        execution kept for its result need not hold its 1 kHz buffers (about 1 MB a run)."""
        records, self._recorder = self.records(), None
        return records

    @property
    def peak_jerk(self) -> tuple[float, float]:
        """Largest commanded jerk norms so far: (linear m/s^3, angular rad/s^3)."""
        return self._peak_jerk.linear, self._peak_jerk.angular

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
        now = time.monotonic()
        if self.status is ExecutionStatus.ACCEPTED:
            self._begin(now)
        if not self._take_requests():  # a cancel ends it; a shifted goal makes a new frame
            return self.status
        state = self.robot.state
        if not self._query(state.tool_position, state.tool_orientation, now):
            return self.status  # ended on a missing, late or invalid answer
        tick = self.robot.tick(self._target)
        self.ticks += 1
        ref = self.robot.reference
        if not tick.ok:
            return self._finish(ExecutionStatus.ABORTED,
                                f"reference generator: {tick.name} {ref.message}".strip())
        state = self.robot.state
        t = state.time - self._t0_sim
        self._record(t, state, ref)
        self._check_end(state, t)
        if self._realtime:
            self.pacer.wait()
        return self.status

    # -- internals ----------------------------------------------------------------------------

    def _begin(self, now: float) -> None:
        self.status = ExecutionStatus.EXECUTING
        self._t0_sim = self.robot.sim.time  # execution time counts from the first tick
        self._last_answer_wall = now
        if self._realtime and self._own_pacer:
            self.pacer.start()

    def _take_requests(self) -> bool:
        """Apply what other threads asked since the last tick; False if the run ended."""
        with self._lock:
            goal, self._pending_goal = self._pending_goal, None
            cancel = self._cancel_requested
        if cancel:
            self._finish(ExecutionStatus.CANCELED, "canceled on request")
            return False
        if goal is not None:
            self._frame = GoalFrame(self._frame.attractor, goal)
        return True

    def _query(self, p: np.ndarray, q: np.ndarray, now: float) -> bool:
        """Ask the source and take its answer as the clock says; False if the run ended."""
        if self._realtime:
            return self._realtime_query(p, q, now)
        return self._lockstep_query(p, q)

    def _lockstep_query(self, p: np.ndarray, q: np.ndarray) -> bool:
        if self.ticks % self._query_every != 0:
            return True
        pipeline = self.options.pipeline
        if (pipeline and len(self._in_flight) >= self.options.pipeline_depth
                and not self._lockstep_answer()):
            return False  # the answer to an earlier query tick's state did not come
        self._submit(p, q)
        self._in_flight.append(self._asked)
        return pipeline or self._lockstep_answer()

    def _submit(self, p: np.ndarray, q: np.ndarray) -> None:
        # the lift to S^3 continues from the previous query's, unless a goal shift made a
        # new frame since (GoalFrame: a per-tick hemisphere choice chatters at a half turn)
        prev = self._asked
        near = prev.state[3:] if prev is not None and self._asked_frame is self._frame else None
        self._asked = self._frame.query(p, q, near)
        self._asked_frame = self._frame
        self.source.submit(self._asked.state)

    def _lockstep_answer(self) -> bool:
        """Wait for the answer of the query in flight and take it; False if the run ended."""
        asked = self._in_flight.popleft()
        timeout = self.options.lockstep_answer_timeout_s
        # one query in flight: its answer is the newest; several: take them in order, so that
        # the run does not depend on when each arrived (reproducible)
        answer = (self.source.poll(timeout) if not self._in_flight
                  else self.source.poll_next(timeout))
        if answer is None:
            self._finish(ExecutionStatus.ABORTED,
                         f"no velocity answer within {self.options.lockstep_answer_timeout_s} s")
            return False
        return self._accept(answer, asked)

    def _accept(self, answer: np.ndarray, asked: SkillQuery | None = None) -> bool:
        """Turn a skill-frame velocity (7,) into the target twist; False (ABORTED) if malformed."""
        a = np.ascontiguousarray(answer, dtype=np.float64)
        if a.shape != (7,) or not np.isfinite(a).all():
            self._finish(ExecutionStatus.ABORTED,
                         f"velocity source answered an invalid velocity (shape {a.shape}, "
                         f"finite {bool(np.isfinite(a).all())})")
            return False
        self._target = (asked or self._asked).twist(a)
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
                self._submit(p, q)
                self._query_sent_wall = now
        return True

    def _record(self, t: float, state, ref) -> None:
        jerk = ref.jerk
        self._peak_jerk.add(jerk)
        if self._recorder is not None:
            self._recorder.add(t, state.tool_position, state.tool_orientation, ref.position,
                               ref.orientation, ref.twist, ref.target, jerk)

    def _errors(self, state) -> tuple[float, float]:
        return goal_errors(state.tool_position, state.tool_orientation, self._frame.goal)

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
                        self._frame.goal.copy(), self.reason)

    def _finish(self, status: ExecutionStatus, reason: str) -> ExecutionStatus:
        self.status = status
        self.reason = reason
        fb = self._make_feedback()
        with self._lock:
            self._feedback = fb
        return status
