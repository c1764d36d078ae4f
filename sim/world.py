"""The PyBullet world: the only module of the project that imports pybullet.

One `Simulation` owns one physics client (its own `physicsClientId`, used in every call), so
several simulations coexist in one process. It loads the Franka Panda of `pybullet_data`
(`franka_panda/panda.urdf`) with a fixed base at the world origin, runs the physics at 1 kHz,
disables the default velocity motors of the arm (torque control) and keeps the fingers open
with position motors.

Frames and units: world frame = robot base frame (z up), metres, seconds, radians, newtons.
The tool frame is the URDF link `panda_grasptarget`: 0.105 m along the hand's z axis from
`panda_hand` (between the fingertips), z pointing out of the gripper. Quaternions (x, y, z, w).

Threading: PyBullet clients are not thread-safe. Call every method from one thread (the
control loop), except `apply_wrench`, which only stores the wrench under a lock and may be
called from any thread.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from itertools import chain

import numpy as np
import pybullet
import pybullet_data

__all__ = [
    "Simulation",
    "RobotState",
    "HOME_JOINTS",
    "JOINT_TORQUE_LIMITS",
    "JOINT_TORQUE_RATE_LIMIT",
    "JOINT_POSITION_LIMITS",
    "TOOL_LINK",
]

# Franka Panda datasheet values (arm joints 1..7).
JOINT_TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # Nm
JOINT_TORQUE_RATE_LIMIT = 1000.0  # Nm/s, per joint
JOINT_POSITION_LIMITS = np.array([  # rad, (lower, upper) of joints 1..7
    [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
    [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]])
# The libfranka "ready" posture: tool 0.31 m in front of the base, 0.49 m up, pointing down.
HOME_JOINTS = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])  # rad
TOOL_LINK = "panda_grasptarget"
FINGER_WIDTH = 0.08  # m, fully open, held by the finger position motors
FINGER_FORCE = 20.0  # N, finger motor force (URDF effort limit)
_URDF = "franka_panda/panda.urdf"
_N_ARM = 7
_chain = chain.from_iterable


@dataclass(frozen=True, slots=True)
class RobotState:
    """One measurement of the robot, world frame.

    joint_positions (7,) rad, joint_velocities (7,) rad/s, tool_position (3,) m,
    tool_orientation (4,) quaternion (x, y, z, w), tool_twist (6,) = (linear m/s, angular rad/s),
    jacobian (6, 7) of the tool frame origin (linear rows first), bias_torques (7,) Nm =
    gravity + Coriolis/centrifugal torques (inverse dynamics at zero joint acceleration),
    mass_matrix (7, 7) kg m^2 of the arm joints (fingers held), time (s) = simulation time of
    the measurement. Every array is C-contiguous float64 (the compiled impedance law takes them
    as they are).
    """

    time: float
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    tool_position: np.ndarray
    tool_orientation: np.ndarray
    tool_twist: np.ndarray
    jacobian: np.ndarray
    bias_torques: np.ndarray
    mass_matrix: np.ndarray

    @property
    def pose(self) -> np.ndarray:
        """(7,) = (px, py, pz, qx, qy, qz, qw), metres and unit quaternion."""
        return np.concatenate((self.tool_position, self.tool_orientation))


class Simulation:
    """A PyBullet Panda in torque control at 1 kHz (DIRECT by default, GUI with `gui=True`).

    Use as a context manager, or call `close()`.
    """

    def __init__(self, *, gui: bool = False, time_step: float = 1e-3, solver_iterations: int = 20,
                 with_floor: bool = True) -> None:
        if not (0.0 < time_step <= 0.01):
            raise ValueError(f"time_step must be in (0, 0.01] s, got {time_step!r}")
        self.time_step = float(time_step)
        self._client = pybullet.connect(pybullet.GUI if gui else pybullet.DIRECT)
        if self._client < 0:
            raise RuntimeError("could not connect to a PyBullet physics server")
        cid = self._client
        pybullet.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        pybullet.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        # numSolverIterations only matters for contacts and joint motors (the fingers): the
        # arm has none of the former, so a lower count than the default 50 saves time.
        pybullet.setPhysicsEngineParameter(fixedTimeStep=self.time_step, numSubSteps=0,
                                           numSolverIterations=solver_iterations,
                                           physicsClientId=cid)
        if with_floor:
            pybullet.loadURDF("plane.urdf", physicsClientId=cid)
        self._body = pybullet.loadURDF(_URDF, useFixedBase=True,
                                       flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                       physicsClientId=cid)
        names = {}
        movable = []
        for j in range(pybullet.getNumJoints(self._body, physicsClientId=cid)):
            info = pybullet.getJointInfo(self._body, j, physicsClientId=cid)
            names[info[12].decode()] = j
            if info[2] != pybullet.JOINT_FIXED:
                movable.append(j)
            # No hidden damping: the controller's damping is the only one, and inverse
            # dynamics (which knows no damping) then compensates exactly.
            pybullet.changeDynamics(self._body, j, linearDamping=0.0, angularDamping=0.0,
                                    jointDamping=0.0, physicsClientId=cid)
        self._movable = movable  # 9 on the Panda: 7 arm joints and 2 fingers
        self._arm = movable[:_N_ARM]
        self._fingers = movable[_N_ARM:]
        self._tool = names[TOOL_LINK]
        self._hand = names["panda_hand"]
        self._zeros9 = [0.0] * len(movable)
        self._zero3 = [0.0, 0.0, 0.0]
        self._wrench_lock = threading.Lock()
        self._wrench: tuple[list[float], list[float]] | None = None
        self._wrench_steps_left = 0
        self.steps = 0
        self.reset()

    # -- lifecycle ---------------------------------------------------------------------------

    def close(self) -> None:
        """Disconnect the physics client (idempotent)."""
        if self._client is not None and self._client >= 0:
            try:
                pybullet.disconnect(physicsClientId=self._client)
            finally:
                self._client = -1

    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def time(self) -> float:
        """Simulation time (s) since construction: steps * time_step."""
        return self.steps * self.time_step

    def reset(self, joints: np.ndarray | None = None) -> None:
        """Put the arm at `joints` (7,) rad (default `HOME_JOINTS`) at rest; clear any wrench.

        The simulation clock keeps running (it is not reset).
        """
        q = HOME_JOINTS if joints is None else np.asarray(joints, dtype=float)
        if q.shape != (_N_ARM,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joints must be 7 finite values in rad, got {joints!r}")
        cid = self._client
        for j, qj in zip(self._arm, q, strict=True):
            pybullet.resetJointState(self._body, j, float(qj), 0.0, physicsClientId=cid)
        for j in self._fingers:
            pybullet.resetJointState(self._body, j, FINGER_WIDTH / 2, 0.0, physicsClientId=cid)
        # Disable the default velocity motors of the arm: torque control from here on.
        pybullet.setJointMotorControlArray(self._body, self._arm, pybullet.VELOCITY_CONTROL,
                                           forces=[0.0] * _N_ARM, physicsClientId=cid)
        pybullet.setJointMotorControlArray(self._body, self._fingers, pybullet.POSITION_CONTROL,
                                           targetPositions=[FINGER_WIDTH / 2] * 2,
                                           forces=[FINGER_FORCE] * 2, physicsClientId=cid)
        with self._wrench_lock:
            self._wrench = None
            self._wrench_steps_left = 0

    # -- measurement and actuation ------------------------------------------------------------

    def measure(self) -> RobotState:
        """Joint state, tool pose and twist, tool Jacobian and bias torques, now."""
        cid, body = self._client, self._body
        js = pybullet.getJointStates(body, self._movable, physicsClientId=cid)
        pos = [s[0] for s in js]
        vel = [s[1] for s in js]
        lin, ang = pybullet.calculateJacobian(body, self._tool, self._zero3, pos, self._zeros9,
                                              self._zeros9, physicsClientId=cid)
        n = len(pos)
        # flat, then reshaped: np.array of nested sequences spends longer finding their shape
        # than copying them (4 us each for these two, a tick)
        jac = np.ascontiguousarray(np.fromiter(_chain(lin + ang), float, 6 * n)
                                   .reshape(6, n)[:, :_N_ARM])
        bias = pybullet.calculateInverseDynamics(body, pos, vel, self._zeros9,
                                                 physicsClientId=cid)
        link = pybullet.getLinkState(body, self._tool, computeForwardKinematics=1,
                                     physicsClientId=cid)
        mass = np.fromiter(_chain(pybullet.calculateMassMatrix(body, pos, physicsClientId=cid)),
                           float, n * n).reshape(n, n)
        dq = np.array(vel[:_N_ARM])
        return RobotState(
            time=self.time,
            joint_positions=np.array(pos[:_N_ARM]),
            joint_velocities=dq,
            tool_position=np.array(link[4]),
            tool_orientation=np.array(link[5]),
            tool_twist=jac @ dq,
            jacobian=jac,
            bias_torques=np.array(bias[:_N_ARM]),
            mass_matrix=np.ascontiguousarray(mass[:_N_ARM, :_N_ARM]),
        )

    def step(self, torques: np.ndarray) -> None:
        """Apply arm joint torques (7,) Nm and any active wrench, then advance one time step.

        The torques are applied as given: limits are the controller's job.
        """
        cid = self._client
        pybullet.setJointMotorControlArray(self._body, self._arm, pybullet.TORQUE_CONTROL,
                                           forces=torques.tolist(), physicsClientId=cid)
        if self._wrench_steps_left:  # unlocked read: a stale value only delays by one step
            with self._wrench_lock:
                if self._wrench_steps_left > 0:
                    force, torque = self._wrench
                    # applyExternalForce lasts one step only, so it is re-applied each step.
                    pos = pybullet.getLinkState(self._body, self._hand,
                                                computeForwardKinematics=1,
                                                physicsClientId=cid)[4]
                    pybullet.applyExternalForce(self._body, self._hand, force, pos,
                                                pybullet.WORLD_FRAME, physicsClientId=cid)
                    pybullet.applyExternalTorque(self._body, self._hand, torque,
                                                 pybullet.WORLD_FRAME, physicsClientId=cid)
                    self._wrench_steps_left -= 1
        pybullet.stepSimulation(physicsClientId=cid)
        self.steps += 1

    def skip_step(self) -> None:
        """Advance the clock one time step without integrating: for a robot at rest (the
        caller's judgement, `Robot.hold`), whose step would change nothing."""
        self.steps += 1

    def apply_wrench(self, force: np.ndarray, torque: np.ndarray = (0.0, 0.0, 0.0),
                     duration_s: float = 0.2) -> None:
        """Push the hand (`panda_hand` link, at its frame origin) with a world-frame force (3,) N
        and torque (3,) Nm during the next `duration_s` seconds of simulation time.

        Replaces any wrench still active. Thread-safe.
        """
        f = np.asarray(force, dtype=float)
        t = np.asarray(torque, dtype=float)
        if f.shape != (3,) or t.shape != (3,) or not np.all(np.isfinite(np.concatenate((f, t)))):
            raise ValueError("force and torque must each be 3 finite values (N, Nm)")
        if not (np.isfinite(duration_s) and 0.0 <= duration_s <= 60.0):
            raise ValueError(f"duration_s must be in [0, 60] s, got {duration_s!r}")
        with self._wrench_lock:
            self._wrench = (f.tolist(), t.tolist())
            self._wrench_steps_left = int(round(duration_s / self.time_step))

    @property
    def wrench_active(self) -> bool:
        return self._wrench_steps_left > 0

    # -- rendering ----------------------------------------------------------------------------

    def camera_image(self, width: int = 320, height: int = 240, *,
                     eye: tuple[float, float, float] = (1.3, 0.9, 0.9),
                     target: tuple[float, float, float] = (0.3, 0.0, 0.35),
                     fov_deg: float = 50.0) -> np.ndarray:
        """RGB snapshot (height, width, 3) uint8 from a camera at `eye` looking at `target` (m).

        Uses the software TinyRenderer, so it works headless.
        """
        if not (1 <= width <= 4096 and 1 <= height <= 4096):
            raise ValueError("width and height must be in [1, 4096] pixels")
        cid = self._client
        view = pybullet.computeViewMatrix(eye, target, (0.0, 0.0, 1.0), physicsClientId=cid)
        proj = pybullet.computeProjectionMatrixFOV(fov_deg, width / height, 0.05, 10.0,
                                                   physicsClientId=cid)
        _, _, rgba, _, _ = pybullet.getCameraImage(width, height, view, proj,
                                                   renderer=pybullet.ER_TINY_RENDERER,
                                                   physicsClientId=cid)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()
