"""`Dashboard`: the cell, live in a browser, through the client library only.

Three loops of our own, none inside a Zenoh callback (the feeds' callbacks only store):
  - the render loop (`run`, RATE_HZ): the newest simulator state -> robot, tool, trail,
    status; the running goal's feedback -> the error series;
  - the slow loop (SLOW_PERIOD_S): skills, jobs, telemetry, the plot, the field arrows;
  - the goal sender: a drag sends many updates; only the newest is sent, one at a time.
Buttons run in viser's callback threads and call the client (every call has a timeout).
"""

from __future__ import annotations

import collections
import logging
import threading
import time

import numpy as np
import viser

from apps.dashboard.panels import DEFAULT_GOAL, PLOT_POINTS, Panels, parse_position
from apps.dashboard.scene import RobotScene
from apps.dashboard.views import field_slice, jobs_rows, liveness_line, skill_rows
from apps.stats import line as telemetry_line
from clients import InvalidRequest, Pose, RSDSError, SkillClient
from clients.telemetry import RobotFeed, TelemetryFeed
from sim.goal import Workspace, validate_goal

log = logging.getLogger("rsds.dashboard")

RATE_HZ = 40.0  # robot updates sent to the page (target: 30 frames per second or more)
SLOW_PERIOD_S = 0.5  # s between two refreshes of the panels
SKILLS_PERIOD_S = 2.0  # s between two skill-list queries
DEFAULT_SKILL = "geodesic"  # the built-in skill every server hosts
STATE_MAX_AGE_S = 1.0  # s: an older state means the simulator is gone
IDLE_PERIOD_S = 0.25  # s between two updates of the page while the robot is at rest
REST_RAD = 1e-4  # rad: joints that moved less than this since the last update are at rest


class Dashboard:
    """One viser server showing one robot of the cell reached by ``client``."""

    def __init__(self, client: SkillClient, server: viser.ViserServer, *, robot: str = "panda"):
        self.client = client
        self.server = server
        self.telemetry = TelemetryFeed(client)
        self.feed = RobotFeed(client, robot)
        self.robot = robot
        self.scene = RobotScene(server)
        self.panels = Panels(server)
        self._lock = threading.Lock()
        # held while an execute request is in flight: a goal sent meanwhile waits for its answer
        # (the simulator's feedback may show the run before the reply reaches us)
        self._starting = threading.Lock()
        self._execution = None  # the clients.Execution started from this page
        self._last_goal_id: str | None = None
        self._goal = np.array(DEFAULT_GOAL)  # the goal the controls hold (accepted or set)
        self._pending_goal: np.ndarray | None = None
        self._goal_event = threading.Event()
        self._errors: collections.deque = collections.deque(maxlen=PLOT_POINTS)
        self._skills: dict[str, object] = {}  # name -> clients.SkillSummary
        self._infos: dict[tuple, object] = {}  # (name, version) -> clients.SkillInfo
        self._demos: dict[tuple, list] = {}  # (name, version) -> demonstrations' positions
        self._demos_drawn: tuple | None = None  # what the scene shows of them
        self._demos_shown = ""  # "<skill>: <count>" drawn, for the status
        self.scene.show_goal(self._goal)
        self._wire()

    # -- controls ---------------------------------------------------------------------------
    def _wire(self) -> None:
        p = self.panels
        self.scene.goal_handle.on_update(lambda _: self._request_goal(self.scene.goal_pose()))
        p.move_goal.on_click(lambda _: self._move_goal_from_text())
        p.execute.on_click(lambda _: self._act("execute", self._do_execute))
        p.cancel.on_click(lambda _: self._act("cancel", self._do_cancel))
        p.reset.on_click(lambda _: self._act("reset", self._do_reset))
        p.push.on_click(lambda _: self._act("push", self._do_push))
        self.server.on_client_connect(lambda c: p.set_notice(
            f"a viewer connected ({len(self.server.get_clients())} open); every tab shares "
            "these controls"))
        self.server.on_client_disconnect(lambda c: p.set_notice(
            f"a viewer left ({len(self.server.get_clients())} open)"))

    def _act(self, what: str, fn) -> None:
        try:
            text = fn()
            log.info("%s: %s", what, text)
            self.panels.set_notice(text)
        except RSDSError as exc:
            log.info("%s refused: %s", what, exc)
            self.panels.set_notice(f"{what} refused: {exc}", error=True)
        except Exception as exc:  # a bug must not take the page down
            log.exception("%s failed", what)
            self.panels.set_notice(f"{what} failed: {type(exc).__name__}: {exc}", error=True)

    def _do_execute(self) -> str:
        skill = self.panels.skill.value
        if skill not in self._skills:
            raise InvalidRequest(f"no hosted skill {skill!r} to execute; choose one")
        with self._starting:
            goal = self._goal.copy()
            execution = self.client.execute(skill, Pose.from_array(goal), timeout=60.0,
                                            robot=self.robot)
            with self._lock:
                old, self._execution = self._execution, execution
                self._errors.clear()
        if old is not None:
            old.close()
        self.scene.clear_trail()
        where = np.round(goal[:3], 3).tolist()
        return f"executing {skill} toward {where} (goal {execution.goal_id})"

    def _do_cancel(self) -> str:
        execution = self._running_own()
        if execution is None:
            return "nothing of this page's runs"
        execution.cancel()
        return f"cancel requested for goal {execution.goal_id}"

    def _do_reset(self) -> str:
        self.client.reset(robot=self.robot)
        self.scene.clear_trail()
        return "robot reset to its home posture"

    def _do_push(self) -> str:
        force = self.panels.push_force_vector()
        self.client.perturb(force=force, duration=0.2, robot=self.robot)
        return f"pushed with {np.round(force, 1).tolist()} N for 0.2 s"

    def _running_own(self):
        execution = self._execution
        return execution if execution is not None and not execution.done else None

    # -- the goal -------------------------------------------------------------------------
    def _move_goal_from_text(self) -> None:
        try:
            position = parse_position(self.panels.goal_text.value)
        except ValueError as exc:
            self.panels.set_notice(str(exc), error=True)
            return
        pose = np.concatenate([position, self._goal[3:]])
        self.scene.show_goal(pose)  # the handle goes there too (back again if it is refused)
        self._request_goal(pose)

    def _request_goal(self, pose: np.ndarray) -> None:
        with self._lock:
            self._pending_goal = np.asarray(pose, dtype=float)
        self._goal_event.set()

    def _send_goals(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if not self._goal_event.wait(0.2):
                continue
            self._goal_event.clear()
            with self._lock:
                pose, self._pending_goal = self._pending_goal, None
            if pose is not None:
                self._send_goal(pose)

    def _send_goal(self, pose: np.ndarray) -> None:
        with self._starting:
            execution = self._running_own()
        log.debug("goal %s for %s", pose[:3], execution and execution.goal_id)
        where = np.round(pose[:3], 3).tolist()
        if execution is None:  # checked as the simulator will check it (sim/goal.py)
            try:
                self._goal = validate_goal(pose, Workspace())
            except ValueError as exc:
                self.scene.show_goal(self._goal)
                self.panels.set_notice(f"goal {where} refused: {exc}", error=True)
                return
            self.panels.set_notice(f"goal set to {where}; Execute runs toward it")
            return
        try:
            execution.shift_goal(Pose.from_array(pose))
        except RSDSError as exc:  # outside the workspace, or the run just ended
            self.scene.show_goal(self._goal)  # the execution keeps its goal: so does the handle
            self.panels.set_notice(f"goal {where} refused: {exc}; the execution keeps its goal "
                                   f"{np.round(self._goal[:3], 3).tolist()}", error=True)
            return
        self._goal = pose
        self.panels.set_notice(f"goal of {execution.goal_id} shifted to {where}")

    # -- loops ----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set: the render loop here, the others in threads."""
        threads = [threading.Thread(target=fn, args=(stop,), name=name, daemon=True)
                   for fn, name in ((self._slow_loop, "panels"), (self._send_goals, "goals"))]
        for t in threads:
            t.start()
        period, next_tick = 1.0 / RATE_HZ, time.monotonic()
        shown, sent_at, said = None, 0.0, None  # joints shown, when, and the status's gist
        while not stop.is_set():
            state = self.feed.state(max_age=STATE_MAX_AGE_S)
            figures = self._status(state)
            gist = tuple(figures.get(k) for k in ("status", "goal_id", "viewers", "demos")) \
                + (figures["lines"][0],)
            q = None if state is None else np.asarray(state["joint_positions"], dtype=float)
            moved = q is not None and (shown is None or np.max(np.abs(q - shown)) > REST_RAD)
            # A robot at rest with nothing new is shown IDLE_PERIOD_S apart: the page handles
            # its messages one after another, and a starved one would queue 40 a second.
            if moved or gist != said or time.monotonic() - sent_at >= IDLE_PERIOD_S:
                if moved:
                    shown = q
                    self.scene.show_robot(q, state["pose"].as_array())
                self.panels.set_status(figures)
                said = gist
                # The robot and its status go in one window of viser's (it gathers what comes
                # within 1/60 s of a first message); the flush sends it now, not 1/60 s later.
                self.server.flush()
                sent_at = time.monotonic()
            next_tick += period
            stop.wait(max(0.0, next_tick - time.monotonic()))
            if time.monotonic() - next_tick > 1.0:  # fell far behind: do not burst
                next_tick = time.monotonic()
        for t in threads:
            t.join(2.0)

    def _status(self, state: dict | None) -> dict:
        figures = {"viewers": len(self.server.get_clients()), "demos": self._demos_shown,
                   "lines": [liveness_line(self.telemetry.services())]}
        if self._demos_shown:
            figures["lines"].append(f"demonstrations drawn (violet): {self._demos_shown}")
        if state is None:
            figures["lines"].append("no state from the simulator (is it running?)")
            return figures
        figures["stamp"] = state.get("stamp", "")
        gid = state.get("goal_id") or self._last_goal_id
        self._last_goal_id = gid
        fb = self.feed.feedback(gid) if gid else None
        pos = np.round(state["pose"].as_array()[:3], 3).tolist()
        figures["lines"].append(f"t = {state['time']:.2f} s  tool at {pos}"
                                + ("  (pushed)" if state.get("wrench_active") else ""))
        if fb is not None:
            figures.update(status=fb["status"], goal_id=gid, skill=fb.get("skill", ""),
                           position_error=f"{fb['position_error']:.5f}")
            figures["lines"].append(
                f"{fb.get('skill', '')} {gid}: {fb['status']}  {fb['position_error'] * 1e3:.1f} mm"
                f"  {np.degrees(fb['orientation_error']):.1f} deg  {fb.get('reason') or ''}")
            self._note_error(fb)
        return figures

    def _note_error(self, fb: dict) -> None:
        t = float(fb["duration"])
        if not self._errors or self._errors[-1][0] != t:
            self._errors.append((t, fb["position_error"] * 1e3,
                                 np.degrees(fb["orientation_error"])))

    def _slow_loop(self, stop: threading.Event) -> None:
        next_skills = 0.0
        while not stop.wait(SLOW_PERIOD_S):
            try:
                if time.monotonic() >= next_skills:
                    next_skills = time.monotonic() + SKILLS_PERIOD_S
                    self._refresh_skills()
                self._refresh_panels()
            except Exception:  # a service gone mid-call: the next round tries again
                log.debug("panel refresh failed", exc_info=True)

    def _refresh_skills(self) -> None:
        skills, why = {}, "no skill server answers"
        try:
            skills = {s.name: s for s in self.client.skills(timeout=1.0)}
        except RSDSError as exc:
            why = str(exc)[:60]
        if not skills:  # none answers (a restart?): the choice waits for the next listing
            self.panels.set_skills([("(skill server unavailable)", "", why, "")])
            return
        for s in skills.values():
            if (s.name, s.model_version) not in self._infos:
                self._infos[(s.name, s.model_version)] = self.client.info(s.name, timeout=1.0)
        executable = sorted(n for n, s in skills.items() if s.ambient_dim == 7)
        selected = self.panels.skill.value
        if executable and tuple(executable) != tuple(self.panels.skill.options):
            self.panels.skill.options = tuple(executable)
            if selected in executable:
                self.panels.skill.value = selected
            else:  # the first listing, or the chosen skill vanished
                self.panels.skill.value = DEFAULT_SKILL if DEFAULT_SKILL in executable \
                    else executable[0]
                if selected in self._skills:
                    self.panels.set_notice(f"skill {selected!r} is no longer hosted; chose "
                                           f"{self.panels.skill.value!r}", error=True)
        self._skills = skills
        self.panels.set_skills(skill_rows(skills, self._infos))

    def _refresh_panels(self) -> None:
        views = self.telemetry.services()
        self.panels.set_telemetry([telemetry_line(v) for v in views])
        trainer = self.telemetry.latest("trainer")
        self.panels.set_jobs(jobs_rows(trainer.frame if trainer and trainer.alive else None))
        with self._lock:
            errors = np.array(self._errors).reshape(-1, 3)
        self.panels.set_errors(errors[:, 0], errors[:, 1], errors[:, 2])
        self._refresh_field()

    def _shown_skill(self):
        """(skill name, its goal (7,)): the running execution's, else the chosen skill's
        toward the goal the controls hold."""
        fb = self.feed.feedback(self._last_goal_id) if self._last_goal_id else None
        if fb is not None and fb["status"] in ("accepted", "executing") and "skill" in fb:
            return fb["skill"], fb["goal"].as_array()
        return self.panels.skill.value, self._goal

    def _refresh_field(self) -> None:
        state = self.feed.state(max_age=STATE_MAX_AGE_S)
        skill, goal = self._shown_skill()
        summary = self._skills.get(skill)
        info = summary and self._infos.get((skill, summary.model_version))
        self._refresh_demos(skill, info, goal)
        if not self.panels.show_field.value or state is None or info is None:
            self.scene.show_field(np.zeros((0, 3)), np.zeros((0, 3)))
            return
        positions, states = field_slice(state["pose"].as_array(), goal, info.attractor)
        velocities = self.client.velocity(skill, states, timeout=1.0)[:, :3]
        self.scene.show_field(positions, velocities)

    def _refresh_demos(self, skill: str, info, goal: np.ndarray) -> None:
        """Draw the skill's demonstrations where the goal shift puts them (its positions move
        by goal - attractor, sim/goal_frame.py), when the skill server knows them."""
        key = None if info is None else (skill, info.model_version)
        if key is not None and key not in self._demos:
            self._demos[key] = []
            if info.demos:
                try:
                    self._demos[key] = [d[:, :3] for d in self.client.demonstrations(
                        skill, timeout=2.0)]
                except RSDSError as exc:  # gone meanwhile: asked again with the next version
                    log.info("demonstrations of %s: %s", skill, exc)
        demos = self._demos.get(key, [])
        offset = np.round(goal[:3] - info.attractor[:3], 4) if demos else np.zeros(3)
        drawn = (key, tuple(offset), bool(demos))
        if drawn != self._demos_drawn:
            self._demos_drawn = drawn
            self.scene.show_demos([d + offset for d in demos])
            self._demos_shown = f"{skill}: {len(demos)}" if demos else ""
