"""The goal frame's lift of a measured rotation to S^3: q*'s hemisphere first, then continuous."""

from __future__ import annotations

import numpy as np
import pytest

from sim import quaternion as quat
from sim.goal_frame import GoalFrame


def _frame(rng) -> GoalFrame:
    attractor = np.concatenate((rng.normal(size=3), quat.normalize(rng.normal(size=4))))
    goal = np.concatenate((rng.normal(size=3), quat.normalize(rng.normal(size=4))))
    return GoalFrame(attractor, goal)


def _half_turn_and_more(frame: GoalFrame, rng, steps: int = 400) -> np.ndarray:
    """World orientations that turn from the goal by 0 to 1.5 pi about one axis, each given
    with a random sign (the simulator's quaternion sign is arbitrary)."""
    axis = quat.normalize(rng.normal(size=3))
    angles = np.linspace(0.0, 1.5 * np.pi, steps)
    turns = np.stack([quat.from_rotation_vector(a * axis) for a in angles])
    qs = quat.multiply(turns, np.broadcast_to(frame.goal[3:], turns.shape))
    return qs * rng.choice([-1.0, 1.0], size=(steps, 1))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_first_query_takes_the_attractors_hemisphere(seed):
    rng = np.random.default_rng(seed)
    frame = _frame(rng)
    for q in quat.normalize(rng.normal(size=(50, 4))):
        lifted = frame.query(np.zeros(3), q).state[3:]
        assert lifted @ frame.attractor[3:] >= 0.0
        back = quat.multiply(frame._r_conj, lifted)  # the same rotation as q, either sign
        assert abs(abs(back @ q) - 1.0) < 1e-12


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lift_is_continuous_through_the_half_turn(seed):
    """With the previous lift as reference the lifted path has no jump and leaves q*'s
    hemisphere past the half turn; choosing q*'s hemisphere at every step jumps there."""
    rng = np.random.default_rng(seed)
    frame = _frame(rng)
    near, continuous, per_step = None, [], []
    for q in _half_turn_and_more(frame, rng):
        near = frame.query(np.zeros(3), q, near).state[3:]
        continuous.append(near)
        per_step.append(frame.query(np.zeros(3), q).state[3:])
    continuous, per_step = np.array(continuous), np.array(per_step)
    steps = np.sum(continuous[1:] * continuous[:-1], axis=1)
    assert steps.min() > 0.999  # neighbours stay neighbours on S^3
    assert continuous[-1] @ frame.attractor[3:] < -0.5  # past the boundary, on the far side
    jumps = np.sum(per_step[1:] * per_step[:-1], axis=1)
    assert jumps.min() < -0.99  # the per-step choice flips to the antipode once


def test_the_twist_does_not_depend_on_the_lift():
    """The same rotation asked on either lift, with the skill's answer at that lift of a
    field that is odd under q -> -q, gives the same world twist."""
    rng = np.random.default_rng(3)
    frame = _frame(rng)
    q = quat.normalize(rng.normal(size=4))
    omega = rng.normal(size=3)
    twists = []
    for sign in (1.0, -1.0):
        near = sign * frame.query(np.zeros(3), q).state[3:]
        asked = frame.query(np.zeros(3), q, near)
        qdot = quat.qdot_from_angular_velocity(asked.state[3:], omega)
        twists.append(asked.twist(np.concatenate((np.zeros(3), qdot))))
    np.testing.assert_allclose(twists[0], twists[1], atol=1e-12)
