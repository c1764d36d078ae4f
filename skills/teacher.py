"""The scripted teacher: guide paths for the paper's two Panda tasks (section 4.2), with the
variability of a person's hand (seeded). The simulator's hand guiding turns each guide path
into a demonstration (apps/make_shipped.py records them; what is recorded is the robot's
measured tool pose, never these paths).

- *grasp*: from a start above and beside the object, with the hand leaning, over the object
  (straightening on the way) and straight down onto the grasp pose, turning 90 degrees about
  the tool axis on the way down.
- *draw*: a V-shaped stroke in the horizontal plane of the table, the tool pointing down and
  its x axis facing the direction of motion, so the orientation turns at the V's vertex; the
  pen leans into the stroke with its speed, upright at both ends.

A guide path is (poses (N, 7), times (N,) s from 0): metres and unit quaternions (x, y, z, w),
world frame (the Panda's base), sampled at `GUIDE_RATE_HZ`. Variability: the start pose,
the speed, the path's shape (a sideways bulge, the vertex), and a tremor of about a
millimetre at 8-12 Hz, the band of physiological tremor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["TASKS", "Task", "guide_paths", "GUIDE_RATE_HZ"]

GUIDE_RATE_HZ = 100.0
HAND_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # (x, y, z, w): the tool's z axis pointing down


def _multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product a ⊗ b of quaternions (x, y, z, w), broadcast over leading axes."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz],
                    axis=-1)


def _turn(axis, angle) -> np.ndarray:
    """The unit quaternions of turns by `angle` (N,) about unit `axis` ((3,) or (N, 3))."""
    half = np.asarray(angle, dtype=float)[..., None] / 2
    return np.concatenate([np.sin(half) * axis, np.cos(half)], axis=-1)


def _about_tool_z(q: np.ndarray, angle) -> np.ndarray:
    """q ⊗ (0, 0, sin(a/2), cos(a/2)) for each angle: turns about the tool's own z axis."""
    return _multiply(q, _turn(np.array([0.0, 0.0, 1.0]), angle))


def _min_jerk(n: int) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)
    return u ** 3 * (10 - 15 * u + 6 * u * u)


def _tremor(rng: np.random.Generator, n: int, amplitude: float) -> np.ndarray:
    """(n, 3) m: a sum of three sines in 8-12 Hz with random phases, fading at both ends."""
    t = np.arange(n) / GUIDE_RATE_HZ
    out = np.zeros((n, 3))
    for _ in range(3):
        f = rng.uniform(8.0, 12.0)
        out += np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 2 * np.pi, 3))
    return amplitude / 3 * out * np.sin(np.pi * np.linspace(0, 1, n))[:, None]


def _timed(path: np.ndarray, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions (M, 3) along a curve, re-timed by arc length with a minimum-jerk profile of
    mean speed `speed` m/s; returns (indices into the curve (N,) as floats, times (N,))."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(seg)]
    duration = max(arc[-1] / speed, 0.5)
    n = int(duration * GUIDE_RATE_HZ) + 1
    s = _min_jerk(n) * arc[-1]
    return np.interp(s, arc, np.arange(len(path))), np.arange(n) / GUIDE_RATE_HZ


def _bezier(points: np.ndarray, m: int = 400) -> np.ndarray:
    """(m, 3) samples of the Bezier curve with control `points` (K, 3) (de Casteljau)."""
    u = np.linspace(0.0, 1.0, m)[:, None]
    p = [np.broadcast_to(pt, (m, 3)) for pt in points]
    while len(p) > 1:
        p = [(1 - u) * a + u * b for a, b in zip(p[:-1], p[1:], strict=True)]
    return p[0]


@dataclass(frozen=True)
class Task:
    name: str
    target: np.ndarray  # (7,) the common end of the demonstrations
    description: str

    def guide_path(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        return _PATHS[self.name](self, rng)


def _lean(q: np.ndarray, axis: np.ndarray, angle) -> np.ndarray:
    """r(axis_i, angle_i) ⊗ q_i: q (N, 4) turned about world axes (N, 3) (unit) by angles (N,)."""
    return _multiply(_turn(axis, angle), q)


def _smooth(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3 - 2 * s)


def _grasp(task: Task, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    p_star, q_star = task.target[:3], task.target[3:]
    # before the object (12-20 cm from above it, toward the robot, within 30 deg of the
    # line from the object to the robot) and 15-25 cm higher
    side, reach = math.radians(rng.uniform(150.0, 210.0)), rng.uniform(0.12, 0.2)
    start = p_star + np.array([reach * math.cos(side), reach * math.sin(side),
                               rng.uniform(0.15, 0.25)])
    # over the object first, then straight down onto it: a pre-grasp pose 8-12 cm above
    above = p_star + np.array([0.0, 0.0, rng.uniform(0.08, 0.12)])
    over = np.array([above[0], above[1], start[2]]) + rng.normal(0.0, 0.02, 3) * [1, 1, 0.3]
    transit = _bezier(np.array([start, over, above]), 300)
    curve = np.vstack([transit, np.linspace(above, p_star, 101)[1:]])
    idx, times = _timed(curve, rng.uniform(0.06, 0.1))
    pos = np.array([np.interp(idx, np.arange(len(curve)), curve[:, k]) for k in range(3)]).T
    # the hand starts leaning (its tool axis 25-40 deg off the vertical, toward the object)
    # and straightens on the way over (the first 60% of the time); it turns the gripper 90 deg
    # onto the object from 35% of the time to the end, mostly on the way down: two turns about
    # different axes, mostly one after the other, so the orientation path is not a geodesic
    # of S^3 (the built-in skill turns about their composite axis at once). Slow enough for
    # the guide's spring: peak rates about 1 rad/s.
    u = times / times[-1]
    to_object = np.r_[p_star[:2] - start[:2], 0.0]
    lean_axis = np.cross([0.0, 0.0, 1.0], to_object / np.linalg.norm(to_object))
    lean = math.radians(rng.uniform(25.0, 40.0)) * (1 - _smooth(u / 0.6))
    turn0 = -math.radians(90) + rng.normal(0.0, math.radians(8))
    turn = turn0 * (1 - _smooth((u - 0.35) / 0.65))
    quats = _lean(_about_tool_z(q_star, turn), lean_axis, -lean)
    pos += _tremor(rng, len(pos), 0.001)
    return np.hstack([pos, quats]), times


def _draw(task: Task, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    end = task.target[:3]
    heading_out = math.radians(45)  # the second leg runs toward +x +y at the end
    leg2 = rng.uniform(0.12, 0.16)
    vertex = end - leg2 * np.array([math.cos(heading_out), math.sin(heading_out), 0.0])
    vertex[:2] += rng.normal(0.0, 0.01, 2)
    heading_in = -heading_out + rng.normal(0.0, math.radians(5))  # the V's first leg
    leg1 = rng.uniform(0.12, 0.16)
    start = vertex - leg1 * np.array([math.cos(heading_in), math.sin(heading_in), 0.0])
    start[2] += rng.normal(0.0, 0.005)
    r = 0.02  # m: the hand rounds the vertex
    d_in = (vertex - start) / np.linalg.norm(vertex - start)
    d_out = (end - vertex) / np.linalg.norm(end - vertex)
    corner = _bezier(np.array([vertex - r * d_in, vertex, vertex + r * d_out]), 60)
    curve = np.vstack([np.linspace(start, vertex - r * d_in, 200)[:-1], corner,
                       np.linspace(vertex + r * d_out, end, 200)[1:]])
    idx, times = _timed(curve, rng.uniform(0.06, 0.1))
    pos = np.array([np.interp(idx, np.arange(len(curve)), curve[:, k]) for k in range(3)]).T
    tangent = np.gradient(curve, axis=0)
    yaw = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    yaw = np.interp(idx, np.arange(len(curve)), yaw)
    # hand down with the tool's x axis along the motion: a turn about the tool axis by -yaw
    # (the hand-down frame mirrors y), so q = q_down ⊗ Rz(-yaw); and the pen leans into the
    # stroke as a hand's does (its top ahead, up to 20-30 deg at full speed, upright at rest),
    # so the orientation path leaves the geodesic between the upright start and end
    speed = np.gradient(idx)
    lean = math.radians(rng.uniform(20.0, 30.0)) * speed / speed.max()
    heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
    quats = _lean(_about_tool_z(HAND_DOWN, -yaw), np.cross([0.0, 0.0, 1.0], heading), lean)
    pos += _tremor(rng, len(pos), 0.001)
    return np.hstack([pos, quats]), times


_PATHS = {"grasp": _grasp, "draw": _draw}
TASKS = {
    "grasp": Task("grasp", np.array([0.5, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0]),
                  "grasp approach: over the object, then straight down onto it, turning 90 "
                  "deg about the tool axis"),
    "draw": Task("draw", np.r_[0.55, 0.1, 0.2, _about_tool_z(HAND_DOWN, -math.radians(45))],
                 "drawing: a V-shaped stroke in the table's plane, the tool facing the "
                 "direction of motion"),
}


def guide_paths(task: str, n: int = 10, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """`n` guide paths (poses (N, 7), times (N,)) of `task` ('grasp' or 'draw'), seeded."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {sorted(TASKS)}")
    rng = np.random.default_rng(seed)
    return [TASKS[task].guide_path(rng) for _ in range(n)]
