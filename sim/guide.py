"""The guide of hand guiding: a bounded virtual spring from the tool to a guide pose, and the
guide path that a teacher streams (what a person's hand does to a compliant robot).

    F = clip(K_t (p_g - p) + D_t (v_g - v), F_max)          N, world frame, at the tool
    M = clip(K_r Log(q_g ⊗ q^*) + D_r (ω_g - ω), M_max)     N m, world frame

The defaults (docs/sim.md): K_t = 300 N/m, K_r = 20 N m/rad, caps 30 N and 3 N m, the hand's
own damping D_t = 30 N s/m, D_r = 2.5 N m s/rad on the *relative* velocity (so it adds no lag
at steady speed; with the teach damping it makes the guided hand about 0.7 critically
damped). Moving at speed v against the robot's teach damping D (sim/teach.py), the tool
trails the guide by the spring's lag D v / K in steady state (`GuideSpring.lag`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import quaternion as quat

__all__ = ["GuideSpring", "GuidePath", "slerp"]


@dataclass(frozen=True)
class GuideSpring:
    stiffness: float = 300.0  # N/m
    rotational_stiffness: float = 20.0  # N m/rad
    damping: float = 30.0  # N s/m, on the relative velocity (the hand's own damping)
    rotational_damping: float = 2.5  # N m s/rad: the wrist's ~0.3 kg m^2 about the tool axis
    max_force: float = 30.0  # N
    max_torque: float = 3.0  # N m

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"guide spring {name} must be finite and >= 0, got {value!r}")
        if self.stiffness <= 0.0 or self.rotational_stiffness <= 0.0:
            raise ValueError("guide spring stiffnesses must be > 0")

    def wrench(self, position: np.ndarray, orientation: np.ndarray, twist: np.ndarray,
               guide: np.ndarray, guide_twist: np.ndarray) -> np.ndarray:
        """(6,) wrench (N, N m) on the tool at pose (position (3,), orientation (4,)) moving
        with `twist` (6,), toward `guide` (7,) moving with `guide_twist` (6,)."""
        w = np.empty(6)
        w[:3] = self.stiffness * (guide[:3] - position) \
            + self.damping * (guide_twist[:3] - twist[:3])
        rot = quat.to_rotation_vector(quat.multiply(guide[3:], quat.conjugate(orientation)))
        w[3:] = self.rotational_stiffness * rot \
            + self.rotational_damping * (guide_twist[3:] - twist[3:])
        _clip_norm(w[:3], self.max_force)
        _clip_norm(w[3:], self.max_torque)
        return w

    def lag(self, speed: float, angular_speed: float, damping: float,
            rotational_damping: float) -> tuple[float, float]:
        """Steady-state lag (m, rad) of the tool behind a guide moving at `speed` (m/s) and
        `angular_speed` (rad/s) against the robot's teach damping (N s/m, N m s/rad)."""
        return (min(damping * speed, self.max_force) / self.stiffness,
                min(rotational_damping * angular_speed, self.max_torque)
                / self.rotational_stiffness)


def _clip_norm(v: np.ndarray, limit: float) -> None:
    n = math.sqrt(float(v @ v))
    if n > limit:
        v *= limit / n


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """The rotation a fraction `s` of the way from q0 to q1 (unit quaternions, shorter arc)."""
    q1 = quat.flip_to_hemisphere(q1, q0)
    step = quat.to_rotation_vector(quat.multiply(q1, quat.conjugate(q0)))
    return quat.multiply(quat.from_rotation_vector(step * s), q0)


class GuidePath:
    """Guide poses (N, 7) at times (N,) s from the path's start (0, strictly increasing);
    linear in position, slerp in orientation between them, held at the last one after."""

    def __init__(self, poses: np.ndarray, times: np.ndarray) -> None:
        self.poses = np.array(poses, dtype=float).reshape(-1, 7)
        self.times = np.array(times, dtype=float).reshape(-1)
        if len(self.times) != len(self.poses) or len(self.times) == 0:
            raise ValueError("a guide path needs as many times as poses, at least one")
        if self.times[0] != 0.0 or np.any(np.diff(self.times) <= 0.0):
            raise ValueError("guide path times must start at 0 and increase strictly")
        for i in range(1, len(self.poses)):  # sign continuity: interpolate the short way
            self.poses[i, 3:] = quat.flip_to_hemisphere(self.poses[i, 3:], self.poses[i - 1, 3:])

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(guide pose (7,), guide twist (6,)) at time t s of the path."""
        times, poses = self.times, self.poses
        if t >= times[-1] or len(times) == 1:
            return poses[-1].copy(), np.zeros(6)
        t = max(t, 0.0)
        i = int(np.searchsorted(times, t, side="right")) - 1
        dt = times[i + 1] - times[i]
        s = (t - times[i]) / dt
        a, b = poses[i], poses[i + 1]
        pose = np.concatenate((a[:3] + s * (b[:3] - a[:3]), slerp(a[3:], b[3:], s)))
        omega = quat.to_rotation_vector(quat.multiply(b[3:], quat.conjugate(a[3:]))) / dt
        return pose, np.concatenate(((b[:3] - a[:3]) / dt, omega))


def path_through(waypoints: np.ndarray, speed: float, angular_speed: float,
                 settle_s: float = 0.0, samples_per_leg: int = 20) -> GuidePath:
    """A guide path through `waypoints` (N, 7) as a hand moves: each leg starts and ends at
    rest with a smoothstep profile whose peak speeds are at most `speed` m/s and
    `angular_speed` rad/s; then held `settle_s` s at the last waypoint."""
    w = np.asarray(waypoints, dtype=float).reshape(-1, 7)
    if not (speed > 0 and angular_speed > 0 and settle_s >= 0 and samples_per_leg >= 1):
        raise ValueError("speed and angular_speed must be > 0, settle_s >= 0")
    poses, times = [w[0]], [0.0]
    u = np.linspace(0.0, 1.0, samples_per_leg + 1)[1:]
    for a, b in zip(w[:-1], w[1:], strict=True):
        # smoothstep's peak speed is 1.5 times its mean
        leg = 1.5 * max(float(np.linalg.norm(b[:3] - a[:3])) / speed,
                        float(quat.angle_between(a[3:], b[3:])) / angular_speed, 1e-2)
        for ui in u:
            s = ui * ui * (3.0 - 2.0 * ui)
            poses.append(np.concatenate((a[:3] + s * (b[:3] - a[:3]), slerp(a[3:], b[3:], s))))
            times.append(times[-1] + leg / samples_per_leg)
    if settle_s > 0:
        poses.append(w[-1])
        times.append(times[-1] + settle_s)
    return GuidePath(np.array(poses), np.array(times))
