"""Fixtures of the simulator tests: one DIRECT-mode Panda per module, and the geodesic skill."""

from __future__ import annotations

import numpy as np
import pytest

from sim import Robot, Simulation
from sim import quaternion as quat


def s3_log(q: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Log map of the unit sphere S^3 at q: the tangent vector at q toward y, length = angle."""
    c = float(np.clip(q @ y, -1.0, 1.0))
    u = y - c * q
    n = float(np.linalg.norm(u))
    return u * (np.arccos(c) / n) if n > 1e-12 else np.zeros(4)


def geodesic_skill(attractor: np.ndarray, speed: float = 0.25, slowdown_radius: float = 0.05):
    """The project's built-in skill on R^3 x S^3: v = k(d) Log_x(x*) / |Log_x(x*)|,
    k(d) = speed * tanh(d / slowdown_radius), d = |Log_x(x*)| (m and rad of S^3 mixed)."""
    a = np.asarray(attractor, dtype=float)

    def velocity(x: np.ndarray) -> np.ndarray:
        log = np.concatenate((a[:3] - x[:3], s3_log(x[3:], a[3:])))
        d = float(np.linalg.norm(log))
        if d < 1e-12:
            return np.zeros(7)
        return log * (speed * np.tanh(d / slowdown_radius) / d)

    return velocity


@pytest.fixture(scope="module")
def robot():
    with Simulation() as sim:
        yield Robot(sim)


@pytest.fixture
def home_robot(robot):
    robot.reset()
    return robot


@pytest.fixture(scope="session")
def skill():
    """(attractor, velocity function): a deliberately non-trivial attractor, so the goal
    shift transform is exercised in every executor test."""
    attractor = np.concatenate(([0.1, -0.2, 0.3],
                                quat.from_rotation_vector(np.array([0.4, -1.0, 2.0]))))
    return attractor, geodesic_skill(attractor)
