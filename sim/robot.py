"""One control tick = measure, advance the Ruckig reference, impedance torque, one physics step.

`Robot` composes a `Simulation`, a `TwistReference` and a `CartesianImpedance`. With no
execution running, `hold()` holds the robot where its reference is: a `tick()` with zero
target twist, until the robot is at rest, and then only the clock's step (see `hold`).
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np

from . import _impedance_kernel, _pose_kernel
from .impedance import CartesianImpedance, Gains
from .reference import Limits, ReferenceStatus, TwistReference
from .world import HOME_JOINTS, RobotState, Simulation

__all__ = ["Robot"]

_ZERO_TWIST = np.zeros(6)
# At rest: every joint slower than this (rad/s) for REST_TICKS ticks in a row, with the
# reference at rest and no push. 1e-4 rad/s moves the tool < 0.1 um per tick; held that long
# it also bounds what is left of the holding law's force (a = dq/dt < 1e-3 rad/s^2).
REST_JOINT_SPEED = 1e-4  # rad/s
REST_TICKS = 100
_DEFAULT_GAINS = Gains()  # frozen dataclasses, so one instance serves every default
_DEFAULT_LIMITS = Limits()



@cache
def _load_kernels() -> None:
    """The compiled kernels, once a process, when the first Robot is made rather than in the
    first tick that needs them: numba's first call in a process takes about 0.4 s even from its
    cache, which stalled the first execution of a simulator service (docs/performance.md,
    "Issue 17 measured again on a Zen 5 host")."""
    _impedance_kernel.warm_up()
    _pose_kernel.warm_up()

class Robot:
    """The simulated Panda under Cartesian impedance with a jerk-limited twist reference.

    follow_window_m / follow_window_rad: the reference is kept within this distance of the
    measured tool pose (see `TwistReference.follow`). The defaults (1 cm, 0.05 rad) are about
    seven times the largest tracking error at the default limits (1.5 mm, 0.006 rad), so they
    never act in free motion, only when the robot is held or pushed away from its reference.
    """

    def __init__(self, sim: Simulation, *, gains: Gains = _DEFAULT_GAINS,
                 limits: Limits = _DEFAULT_LIMITS,
                 home_joints: np.ndarray = HOME_JOINTS, follow_window_m: float = 0.01,
                 follow_window_rad: float = 0.05) -> None:
        self.sim = sim
        self.home_joints = np.array(home_joints, dtype=float)
        self.controller = CartesianImpedance(gains, self.home_joints, sim.time_step)
        self.reference = TwistReference(limits, sim.time_step)
        self.follow_window_m = float(follow_window_m)
        self.follow_window_rad = float(follow_window_rad)
        self.state: RobotState = sim.measure()
        self.teach = None  # the `sim.teach.TeachMode` while one is on: it owns the ticks then
        self._still = 0  # ticks in a row that found the robot at rest (see `hold`)
        self._still_state = None  # the state those ticks left; any other step replaces it
        self.reset(self.home_joints)
        _load_kernels()

    @property
    def time_step(self) -> float:
        return self.sim.time_step

    @property
    def limits(self) -> Limits:
        return self.reference.limits

    def reset(self, joints: np.ndarray | None = None) -> RobotState:
        """Reset the arm to `joints` (7,) rad (default: home), reference at rest on the tool.

        Refused in teach mode (leave it first)."""
        if self.teach is not None:
            raise RuntimeError("the robot is in teach mode; leave it before a reset")
        self.sim.reset(self.home_joints if joints is None else joints)
        self.state = self.sim.measure()
        self.reference.reset(self.state.tool_position, self.state.tool_orientation)
        self.controller.reset(self.state)
        self._still = 0
        return self.state

    def tick(self, target_twist: np.ndarray = _ZERO_TWIST) -> ReferenceStatus:
        """One control period toward `target_twist` (6,): linear m/s, angular rad/s, world.

        Uses the measurement taken at the end of the previous tick (`self.state`), leaves the
        new one in `self.state`. On a Ruckig error the reference stays put for this tick (the
        robot holds) and the status says why. Refused while teach mode is on (the two laws
        exclude each other).
        """
        if self.teach is not None:
            raise RuntimeError("the robot is in teach mode; leave it before executing")
        ref = self.reference
        status = ref.update(target_twist)
        state = self.state
        ref.follow(state.tool_position, state.tool_orientation, self.follow_window_m,
                   self.follow_window_rad)
        tau = self.controller.command(state, ref.position, ref.orientation, ref.twist,
                                      ref.acceleration)
        self.sim.step(tau)
        self.state = self.sim.measure()
        self._still = 0  # only `hold` counts the ticks at rest (a tick toward a twist ends it)
        return status

    def hold(self) -> bool:
        """One control period holding the robot where its reference is (zero target twist).

        Once the robot has been at rest for `REST_TICKS` ticks in a row (`REST_JOINT_SPEED`,
        the reference at rest) and nothing pushes it, only the simulation clock advances: the
        physics step of a body at rest under its holding law changes nothing, and it is what
        an idle simulator spends its core on. A push, a tick toward a target, teach mode or a
        reset ends the rest. Returns True if the physics stepped.
        """
        if (self._still >= REST_TICKS and self._still_state is self.state
                and not self.sim.wrench_active and self.teach is None):
            self.sim.skip_step()
            self.state = self._still_state = replace(self.state, time=self.sim.time)
            return False
        # counted on from the last hold only if nothing else moved the robot since
        still = self._still if self._still_state is self.state else 0
        self.tick()
        ref, state = self.reference, self.state
        at_rest = (not ref.twist.any() and not ref.acceleration.any()
                   and abs(state.joint_velocities).max() < REST_JOINT_SPEED)
        self._still = still + 1 if at_rest else 0
        self._still_state = state
        return True

    def track(self, ref_position: np.ndarray, ref_orientation: np.ndarray,
              ref_twist: np.ndarray, ref_acceleration: np.ndarray | None = None) -> RobotState:
        """One period of pure impedance control on an explicit reference (no Ruckig)."""
        tau = self.controller.command(self.state, ref_position, ref_orientation, ref_twist,
                                      ref_acceleration)
        self.sim.step(tau)
        self.state = self.sim.measure()
        return self.state
