"""Teach mode: the Panda compliant as in kinesthetic teaching, guided, and its tool recorded.

The motor torque in teach mode (no Cartesian stiffness: the hand stays where it is put):

    tau  = tau_bias - J^T D twist + N (K_n (q_0 - q) - D_n dq) + tau_limits
    N    = I - J^T Λ J M^-1        the dynamically consistent nullspace: a posture torque
                                   through it causes no tool acceleration, so holding the
                                   elbow at q_0 (the posture at entry) never moves the hand
    tau_limits                     a spring-damper into each joint within `limit_margin` of
                                   its limit (the Panda's datasheet limits, world.py)

tau_bias = gravity + Coriolis (inverse dynamics at zero acceleration), as in impedance.py.
The guide (sim/guide.py) is not a motor torque: it is an external wrench on the tool, a
person's hand, applied as J^T w on top of the motors' torque. What is recorded is the
measured tool pose, never the guide.

Entering and leaving blend the two torque laws over `transition_s` with a smoothstep (the
rate limit of 1000 Nm/s also holds throughout), so the commanded torque does not jump.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from .guide import GuidePath, GuideSpring, path_through
from .impedance import check_gains
from .robot import Robot
from .world import JOINT_POSITION_LIMITS

__all__ = ["TeachGains", "TeachMode", "TeachPhase", "Recording", "teach_demonstration"]

_REGULARISE = 1e-6  # added to the diagonal of Λ^-1, bounds Λ at singularities


@dataclass(frozen=True)
class TeachGains:
    """Teach-mode gains (docs/sim.md).

    damping / rotational_damping  N s/m, N m s/rad   light: a guided hand glides, and stops
                                                     within a few cm when let go
    nullspace_stiffness / _damping  N m/rad, N m s/rad  keeps the posture at entry
    limit_margin / limit_stiffness  rad, N m/rad     the joint-limit spring's reach and rate
    transition_s                  s                  each blend's time (entry; braking and
                                                     blending on exit)
    brake_damping / _rotational   N s/m, N m s/rad   the damping that brings the hand to rest
                                                     before impedance takes over
    """

    damping: float = 15.0
    rotational_damping: float = 1.0
    nullspace_stiffness: float = 10.0
    nullspace_damping: float = 3.0
    limit_margin: float = 0.1
    limit_stiffness: float = 50.0
    transition_s: float = 0.2
    brake_damping: float = 100.0
    brake_rotational_damping: float = 5.0

    def __post_init__(self) -> None:
        check_gains(self, "teach gain")


class TeachPhase(enum.Enum):
    ENTERING = "entering"  # impedance -> teach law
    TEACHING = "teaching"
    BRAKING = "braking"  # the guide lets go, the teach damping rises: the hand comes to rest
    LEAVING = "leaving"  # teach law -> impedance on a reference from the pose reached
    OFF = "off"


class TeachMode:
    """Teach mode on `robot`, from construction (ENTERING) until `leave()` has blended back
    to impedance control (OFF). `step()` is one 1 ms control tick; call it from the control
    thread instead of `robot.tick()`. While it is not OFF, `robot.tick()` refuses to run.
    """

    def __init__(self, robot: Robot, *, gains: TeachGains | None = None,
                 spring: GuideSpring | None = None) -> None:
        if robot.teach is not None:
            raise RuntimeError("the robot is already in teach mode")
        self.robot = robot
        self.gains = gains = gains or TeachGains()
        self.spring = spring or GuideSpring()
        state = robot.state
        self.posture = state.joint_positions.copy()
        self._damp = np.repeat([gains.damping, gains.rotational_damping], 3)
        self._ramp_ticks = max(1, int(round(gains.transition_s / robot.time_step)))
        self._phase_tick = 0
        self.phase = TeachPhase.ENTERING
        self.path: GuidePath | None = None
        self._path_t0 = 0.0
        self.guide_wrench = np.zeros(6)
        robot.teach = self

    # -- the guide ----------------------------------------------------------------------------
    def guide(self, path: GuidePath | None) -> None:
        """Follow `path` from now (its time 0 = the next tick); None lets go of the hand."""
        self.path = path
        self._path_t0 = self.robot.sim.time

    @property
    def guide_remaining_s(self) -> float:
        """Seconds of simulation until the current guide path ends (0 without one)."""
        if self.path is None:
            return 0.0
        return max(0.0, self.path.duration - (self.robot.sim.time - self._path_t0))

    def leave(self) -> None:
        """Let go: brake the hand to rest, then blend back to impedance control there."""
        if self.phase in (TeachPhase.BRAKING, TeachPhase.LEAVING, TeachPhase.OFF):
            return
        self.phase = TeachPhase.BRAKING
        self._phase_tick = 0

    # -- the tick ---------------------------------------------------------------------------
    def step(self) -> TeachPhase:
        """One control tick: motor torques (blended as the phase says) plus the guide."""
        robot = self.robot
        if self.phase is TeachPhase.OFF:
            raise RuntimeError("teach mode has ended")
        state = robot.state
        ramp = s_of(self._phase_tick, self._ramp_ticks)
        g = self.gains
        brake = np.repeat([g.brake_damping, g.brake_rotational_damping], 3)
        if self.phase is TeachPhase.BRAKING:
            teach = self.torques(state, self._damp + ramp * (brake - self._damp))
        elif self.phase is TeachPhase.LEAVING:
            teach = self.torques(state, brake)
        else:
            teach = self.torques(state)
        s = self._blend()
        if s < 1.0:  # impedance as in Robot.tick (holding, zero target), blended in
            ref = robot.reference
            ref.update(np.zeros(6))
            ref.follow(state.tool_position, state.tool_orientation, robot.follow_window_m,
                       robot.follow_window_rad)
            imp = robot.controller.law(state, ref.position, ref.orientation, ref.twist,
                                       ref.acceleration)
            motor = s * teach + (1.0 - s) * imp
        else:
            motor = teach
        motor = robot.controller.limit(motor)  # the Panda's limits, once
        hand = {TeachPhase.BRAKING: 1.0 - ramp, TeachPhase.LEAVING: 0.0}.get(self.phase, 1.0)
        self.guide_wrench = self._guide_wrench(state) * hand if hand > 0 else np.zeros(6)
        robot.sim.step(motor + state.jacobian.T @ self.guide_wrench)
        robot.state = robot.sim.measure()
        self._advance()
        return self.phase

    def torques(self, state, damping: np.ndarray | None = None) -> np.ndarray:
        """The teach-mode motor torque law (7,) Nm at `state`, before the Panda's limits;
        `damping` (6,) replaces the teach damping (braking on exit)."""
        g = self.gains
        damp = self._damp if damping is None else damping
        jac = state.jacobian
        m_inv_jt = np.linalg.solve(state.mass_matrix, jac.T)  # M^-1 J^T
        lam_inv = jac @ m_inv_jt
        lam_inv.flat[::7] += _REGULARISE
        lam = np.linalg.inv(lam_inv)
        # N = I - J^T Λ J M^-1; its action on a vector without forming it.
        dq = state.joint_velocities
        posture = g.nullspace_stiffness * (self.posture - state.joint_positions) \
            - g.nullspace_damping * dq
        null = posture - jac.T @ (lam @ (m_inv_jt.T @ posture))
        return (state.bias_torques - jac.T @ (damp * state.tool_twist) + null
                + self._limit_torques(state.joint_positions, dq))

    # -- internals ----------------------------------------------------------------------------
    def _limit_torques(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        g = self.gains
        lo, hi = JOINT_POSITION_LIMITS
        below = np.maximum(lo + g.limit_margin - q, 0.0)
        above = np.maximum(q - (hi - g.limit_margin), 0.0)
        near = (below > 0) | (above > 0)
        return g.limit_stiffness * (below - above) - np.where(near, g.nullspace_damping * dq, 0)

    def _guide_wrench(self, state) -> np.ndarray:
        if self.path is None:
            return np.zeros(6)
        pose, twist = self.path.at(self.robot.sim.time - self._path_t0)
        return self.spring.wrench(state.tool_position, state.tool_orientation,
                                  state.tool_twist, pose, twist)

    def _blend(self) -> float:
        """The teach law's share of the motor torque now."""
        s = s_of(self._phase_tick, self._ramp_ticks)
        if self.phase is TeachPhase.ENTERING:
            return s
        if self.phase is TeachPhase.LEAVING:
            return 1.0 - s
        return 1.0

    def _advance(self) -> None:
        self._phase_tick += 1
        if self._phase_tick < self._ramp_ticks:
            return
        if self.phase is TeachPhase.ENTERING:
            self.phase = TeachPhase.TEACHING
        elif self.phase is TeachPhase.BRAKING:  # at rest (nearly): impedance from here
            self.phase = TeachPhase.LEAVING
            self._phase_tick = 0
            self.path = None
            state = self.robot.state
            self.robot.reference.reset(state.tool_position, state.tool_orientation)
        elif self.phase is TeachPhase.LEAVING:  # Robot.tick goes on with the same reference
            self.phase = TeachPhase.OFF
            self.robot.teach = None


def s_of(tick: int, ticks: int) -> float:
    """Smoothstep 0 -> 1 over `ticks` ticks (zero slope at both ends)."""
    s = min(max(tick / ticks, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


class Recording:
    """Measured tool poses at `rate_hz` (1-100) of simulation time: `add(state)` each tick
    keeps a sample whenever a period has passed. Times count from the first sample."""

    MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 100.0

    def __init__(self, rate_hz: float = 10.0) -> None:
        if not (np.isfinite(rate_hz) and self.MIN_RATE_HZ <= rate_hz <= self.MAX_RATE_HZ):
            raise ValueError(f"rate_hz must be in [{self.MIN_RATE_HZ:g}, "
                             f"{self.MAX_RATE_HZ:g}] Hz, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self._times: list[float] = []
        self._poses: list[np.ndarray] = []
        self._t0: float | None = None

    def add(self, state) -> None:
        if self._t0 is None:
            self._t0 = state.time
        t = state.time - self._t0
        # the n-th sample at n / rate (half a tick of slack against rounding)
        if t + 5e-4 >= len(self._times) / self.rate_hz:
            self._times.append(t)
            self._poses.append(state.pose)

    def __len__(self) -> int:
        return len(self._times)

    @property
    def times(self) -> np.ndarray:
        return np.array(self._times)

    @property
    def poses(self) -> np.ndarray:
        return np.array(self._poses).reshape(-1, 7)


def teach_demonstration(robot: Robot, path: GuidePath, *, rate_hz: float = 10.0,
                        settle_s: float = 0.5, approach_speed: float = 0.2) -> Recording:
    """One demonstration by hand guiding, in process: teach mode on, the hand guided to the
    path's start (not recorded), then along `path` and held `settle_s` s (recorded at
    `rate_hz`), teach mode off. Returns the recording of the measured tool pose."""
    mode = TeachMode(robot)
    mode.guide(path_through(np.array([robot.state.pose, path.poses[0]]), approach_speed,
                            4 * approach_speed, settle_s=0.5))
    while mode.guide_remaining_s > 0 or mode.phase is TeachPhase.ENTERING:
        mode.step()
    recording = Recording(rate_hz)
    mode.guide(path)
    end = robot.sim.time + path.duration + settle_s
    while robot.sim.time < end:
        mode.step()
        recording.add(robot.state)
    mode.leave()
    while robot.teach is not None:
        mode.step()
    return recording
