"""Jerk-limited Cartesian reference on Ruckig's velocity interface.

The 6-D twist (linear xyz m/s, angular xyz rad/s, world frame) is Ruckig's state: the
desired twist is Ruckig's target velocity, Ruckig limits its acceleration and jerk, and the
reference pose integrates the limited twist: position by Ruckig's own (exact, piecewise
cubic) integral, orientation by the exponential map, q <- Exp(delta_rotation) ⊗ q.

Limits are bounds on Euclidean norms (as the Panda's Cartesian limits are). Ruckig bounds
each axis separately, so each axis gets limit / sqrt(3): the norm of the commanded linear
(angular) acceleration and jerk then stays below the stated limit. The target twist's norm
is clipped to the velocity limit (direction kept) before it reaches Ruckig.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import ruckig

from . import _pose_kernel as _kernel
from . import quaternion as quat

__all__ = ["Limits", "TwistReference", "ReferenceStatus", "PANDA_CARTESIAN_LIMITS"]

# Franka Panda datasheet, Cartesian limits (the upper bounds `Limits` accepts).
PANDA_CARTESIAN_LIMITS = {
    "linear_velocity": 1.7,  # m/s
    "linear_acceleration": 13.0,  # m/s^2
    "linear_jerk": 6500.0,  # m/s^3
    "angular_velocity": 2.5,  # rad/s
    "angular_acceleration": 25.0,  # rad/s^2
    "angular_jerk": 12500.0,  # rad/s^3
}


@dataclass(frozen=True)
class Limits:
    """Norm limits of the commanded twist. Defaults are conservative: about 30% of the Panda's
    velocity limits, 15-20% of its acceleration limits and 4-8% of its jerk limits, which keeps
    the impedance tracking error at a few millimetres (tests/sim/test_impedance.py).
    """

    linear_velocity: float = 0.5  # m/s
    linear_acceleration: float = 2.0  # m/s^2
    linear_jerk: float = 250.0  # m/s^3
    angular_velocity: float = 1.0  # rad/s
    angular_acceleration: float = 5.0  # rad/s^2
    angular_jerk: float = 1000.0  # rad/s^3

    def __post_init__(self) -> None:
        for name, upper in PANDA_CARTESIAN_LIMITS.items():
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 < value <= upper):
                raise ValueError(f"limit {name} must be in (0, {upper}] (Panda), got {value!r}")


class ReferenceStatus(enum.IntEnum):
    """Ruckig's result codes as values (the control loop does not raise)."""

    WORKING = ruckig.Result.Working.value
    FINISHED = ruckig.Result.Finished.value  # the target twist is reached
    ERROR = ruckig.Result.Error.value
    ERROR_INVALID_INPUT = ruckig.Result.ErrorInvalidInput.value
    ERROR_POSITIONAL_LIMITS = ruckig.Result.ErrorPositionalLimits.value
    ERROR_EXECUTION_TIME = ruckig.Result.ErrorExecutionTimeCalculation.value
    ERROR_SYNCHRONIZATION = ruckig.Result.ErrorSynchronizationCalculation.value

    @property
    def ok(self) -> bool:
        return self in _OK


_STATUS = {result: ReferenceStatus(result.value) for result in ruckig.Result.__members__.values()}
_OK = (ReferenceStatus.WORKING, ReferenceStatus.FINISHED)
_SQRT3 = math.sqrt(3.0)
_ZEROS6 = [0.0] * 6  # Ruckig copies what it is given


class TwistReference:
    """Reference pose and twist, advanced one `time_step` per `update(target_twist)`.

    Attributes (world frame, valid after each update): position (3,) m, orientation (4,),
    twist (6,), acceleration (6,), jerk (6,) — the commanded ones. `message` holds Ruckig's
    text after an error.
    """

    def __init__(self, limits: Limits, time_step: float) -> None:
        self.limits = limits
        self.time_step = float(time_step)
        self._otg = ruckig.Ruckig(6, self.time_step)
        self._inp = ruckig.InputParameter(6)
        self._out = ruckig.OutputParameter(6)
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        # Phase synchronisation keeps the twist changing along a straight line in twist
        # space, so the direction of motion bends smoothly instead of axis by axis.
        inp.synchronization = ruckig.Synchronization.Phase
        lv, av = limits.linear_velocity, limits.angular_velocity
        inp.max_velocity = [lv] * 3 + [av] * 3  # unused by the velocity interface
        inp.max_acceleration = [limits.linear_acceleration / _SQRT3] * 3 + \
            [limits.angular_acceleration / _SQRT3] * 3
        inp.max_jerk = [limits.linear_jerk / _SQRT3] * 3 + [limits.angular_jerk / _SQRT3] * 3
        self.position = np.zeros(3)
        self.orientation = quat.IDENTITY.copy()
        self.twist = np.zeros(6)
        self.acceleration = np.zeros(6)
        self.jerk = np.zeros(6)
        self.target = np.zeros(6)
        self.status = ReferenceStatus.FINISHED
        self.message = ""

    def reset(self, position: np.ndarray, orientation: np.ndarray) -> None:
        """Start at rest at this pose (m, quaternion)."""
        self.position = _kernel.vector(position, 3, "a reference position").copy()
        self.orientation = _kernel.vector(orientation, 4, "a reference quaternion").copy()
        self.twist[:] = 0.0
        self.acceleration[:] = 0.0
        self.jerk[:] = 0.0
        self.target[:] = 0.0
        inp = self._inp
        inp.current_position = [0.0] * 6
        inp.current_velocity = [0.0] * 6
        inp.current_acceleration = [0.0] * 6
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6
        self.status = ReferenceStatus.FINISHED
        self.message = ""

    def clip_twist(self, twist: np.ndarray) -> np.ndarray:
        """twist (6,) with its linear and angular norms clipped to the velocity limits."""
        out = _kernel.vector(twist, 6, "a twist (linear m/s, angular rad/s)")
        return _kernel.clip_twist(out, self.limits.linear_velocity, self.limits.angular_velocity)

    def update(self, target_twist: np.ndarray) -> ReferenceStatus:
        """Advance one time step toward `target_twist` (6,) (norm-clipped first).

        On an error the reference brakes nothing and keeps its pose and twist unchanged for
        this tick (the caller decides: the executor aborts).
        """
        target = self.clip_twist(target_twist)
        self.target = target
        inp, out = self._inp, self._out
        inp.target_velocity = target.tolist()
        # The positions only serve as the integral of this step: restart them at zero so
        # they never grow (Ruckig's position is meaningless for the angular axes anyway).
        inp.current_position = _ZEROS6
        try:
            result = self._otg.update(inp, out)
        except ruckig.RuckigError as err:  # the Python binding raises instead of returning
            self.status = ReferenceStatus.ERROR_INVALID_INPUT
            self.message = str(err).strip()
            return self.status
        status = _STATUS.get(result)  # one lookup where ReferenceStatus(value) costs a microsecond
        self.status = ReferenceStatus(result.value) if status is None else status
        if self.status not in _OK:
            self.message = f"ruckig returned {result}"
            return self.status
        self.position, self.orientation = _kernel.integrate(self.position, self.orientation,
                                                            np.array(out.new_position))
        self.twist = np.array(out.new_velocity)
        self.acceleration = np.array(out.new_acceleration)
        self.jerk = np.array(out.new_jerk)
        out.pass_to_input(inp)
        return self.status

    def follow(self, position: np.ndarray, orientation: np.ndarray, window_m: float,
               window_rad: float) -> bool:
        """Drag the reference pose to within `window_m` / `window_rad` of a measured pose.

        This is what makes a push lead to a new path: the reference cannot stay far behind a
        robot that was pushed away from it, so the robot never snaps back by more than the
        window. Returns True if the reference was moved. Continuous in the measured pose.
        """
        self.position, self.orientation, moved = _kernel.follow(
            self.position, self.orientation, _kernel.vector(position, 3, "a measured position"),
            _kernel.vector(orientation, 4, "a measured quaternion"), float(window_m),
            float(window_rad))
        return moved
