"""Cartesian impedance control of the tool frame, in joint torques.

    F    = Λ a_ref - K e_pose - D (J dq - twist_ref)          (6,) tool wrench, world frame
    Λ    = (J M^-1 J^T)^-1                                    Cartesian inertia at the tool
    D    = ζ (Λ^½ K^½ + K^½ Λ^½)                              damping ratio ζ everywhere
    tau  = J^T F + N (K_n (q_home - q) - D_n dq) + tau_bias   (7,)
    N    = I - J^T pinv(J^T)                                  nullspace of the task wrench

e_pose = (p - p_ref, Log(q ⊗ q_ref^*)): position error (m) and world-frame rotation-vector
error (rad). tau_bias = gravity + Coriolis (inverse dynamics at zero acceleration). The
command is then rate-limited (1000 Nm/s) and saturated (87/12 Nm), as the Panda requires.

This is the structure of libfranka's `cartesian_impedance_example_controller`, with three
additions: the reference twist as damping feed-forward, the reference acceleration through
the Cartesian inertia (Λ a_ref; the J̇ q̇ term is neglected, being second order in the speeds),
and damping shaped by Λ (the "factorization design" of Albu-Schäffer et al. 2003), because the
Panda's apparent mass at the tool differs several-fold between directions and constant
damping gains leave some of them underdamped (a rotation step overshot by 30 %).

The law runs compiled (`sim._impedance_kernel`, numba): in numpy its forty small operations
cost more than the physics step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _impedance_kernel as _kernel
from .world import JOINT_TORQUE_LIMITS, JOINT_TORQUE_RATE_LIMIT, RobotState

__all__ = ["Gains", "CartesianImpedance"]

# added to the diagonals of J M^-1 J^T and J J^T: it bounds Λ and keeps the nullspace
# projector J^T (J J^T)^-1 J defined at singularities
_NULLSPACE_DAMPING = 1e-6  # m^2


def _contiguous(a) -> np.ndarray:
    """a as a C-contiguous float64 array (itself when it is one already): the compiled law
    takes one layout, so it is compiled once."""
    return np.ascontiguousarray(a, dtype=np.float64)


@dataclass(frozen=True)
class Gains:
    """Impedance gains. Defaults are justified by `tests/sim/test_impedance.py` (docs/sim.md).

    translational_stiffness  N/m        1500: 2 mm tracking error at the default limits; a 30 N
                                        push still moves the tool 2 cm (compliant, visible)
    rotational_stiffness     Nm/rad     100: 0.6 deg tracking error at 1 rad/s, 5 rad/s^2
    damping_ratio            1          critical in every Cartesian direction (D from Λ)
    nullspace_stiffness      Nm/rad     10: holds the elbow near the home posture
    nullspace_damping        N m s/rad  3
    """

    translational_stiffness: float = 1500.0
    rotational_stiffness: float = 100.0
    damping_ratio: float = 1.0
    nullspace_stiffness: float = 10.0
    nullspace_damping: float = 3.0

    def __post_init__(self) -> None:
        check_gains(self, "gain")


def check_gains(gains, what: str) -> None:
    """Every field of a gains dataclass finite and >= 0, or ValueError naming it."""
    for name, value in gains.__dict__.items():
        if not (np.isfinite(value) and value >= 0.0):
            raise ValueError(f"{what} {name} must be finite and >= 0, got {value!r}")


class CartesianImpedance:
    """Torque command for a tool-frame reference pose and twist, with the Panda's torque limits.

    `home_joints` (7,) rad is the nullspace posture. Call `reset(state)` when the robot is
    reset, so the rate limiter starts from the torque that holds it (no initial sag).
    """

    def __init__(self, gains: Gains, home_joints: np.ndarray, time_step: float, *,
                 torque_limits: np.ndarray = JOINT_TORQUE_LIMITS,
                 torque_rate_limit: float = JOINT_TORQUE_RATE_LIMIT) -> None:
        self.gains = gains
        self.home_joints = np.array(home_joints, dtype=float)
        self.torque_limits = np.array(torque_limits, dtype=float)
        self.max_torque_step = float(torque_rate_limit) * time_step  # Nm per tick
        self._k = np.repeat([gains.translational_stiffness, gains.rotational_stiffness], 3)
        self._sqrt_k = np.sqrt(self._k)
        # floats for the compiled law whatever numbers the gains hold (an int is another compile)
        self._damping = (float(gains.damping_ratio), float(gains.nullspace_stiffness),
                         float(gains.nullspace_damping))
        self._zero6 = np.zeros(6)
        self._error = np.zeros(6)
        self.torques = np.zeros(7)
        self.acceleration_feedforward = True

    def reset(self, state: RobotState) -> None:
        """Start the rate limiter from the bias torques of `state` (the robot held at rest)."""
        self.torques = state.bias_torques.copy()

    @property
    def last_error(self) -> np.ndarray:
        """(6,) pose error of the last command: position (m), rotation vector (rad)."""
        return self._error

    def command(self, state: RobotState, ref_position: np.ndarray, ref_orientation: np.ndarray,
                ref_twist: np.ndarray, ref_acceleration: np.ndarray | None = None) -> np.ndarray:
        """Joint torques (7,) Nm, rate-limited and saturated; also kept in `self.torques`.

        ref_twist (6,) m/s, rad/s; ref_acceleration (6,) m/s^2, rad/s^2 (None: no feed-forward).
        """
        return self.limit(self.law(state, ref_position, ref_orientation, ref_twist,
                                   ref_acceleration))

    def law(self, state: RobotState, ref_position: np.ndarray, ref_orientation: np.ndarray,
            ref_twist: np.ndarray, ref_acceleration: np.ndarray | None = None) -> np.ndarray:
        """The torque law (7,) Nm of `command`, before the Panda's rate limit and saturation."""
        acc = ref_acceleration is not None and self.acceleration_feedforward
        f64 = _contiguous  # the state's arrays are already (`Simulation.measure` makes them so)
        return _kernel.law(
            self._error, state.tool_position, state.tool_orientation, f64(ref_position),
            f64(ref_orientation), state.jacobian, state.mass_matrix, state.tool_twist,
            f64(ref_twist), f64(ref_acceleration) if acc else self._zero6, acc, self._k,
            self._sqrt_k, *self._damping, _NULLSPACE_DAMPING, self.home_joints,
            state.joint_positions, state.joint_velocities, state.bias_torques)

    def limit(self, tau: np.ndarray) -> np.ndarray:
        """`tau` (7,) Nm rate-limited from the last command and saturated; kept as the last."""
        self.torques = _kernel.limit(_contiguous(tau), self.torques, self.max_torque_step,
                                     self.torque_limits)
        return self.torques
