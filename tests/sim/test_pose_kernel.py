"""The compiled pose arithmetic of the control loop (`sim._pose_kernel`) against the same
formulas in numpy (`sim.quaternion`), on random poses, with every branch taken: small and
large angles, both hemispheres, the follow windows acting and not."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from sim import _pose_kernel as kernel
from sim import quaternion as quat
from sim.goal import goal_errors
from sim.goal_frame import GoalFrame
from sim.reference import Limits, TwistReference
from tests.conftest import REPO

RNG = np.random.default_rng(7)


def unit_quaternions(n: int) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rotation_vectors(n: int) -> np.ndarray:
    """Axes at random, angles from 1e-12 (the series) to pi."""
    axes = RNG.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * np.geomspace(1e-12, math.pi, n)[:, None]


def test_exp_log_and_the_product_are_the_numpy_formulas():
    for v, a, b in zip(rotation_vectors(200), unit_quaternions(200), unit_quaternions(200),
                       strict=True):
        np.testing.assert_allclose(kernel.rotation_exp(*v), quat.from_rotation_vector(v),
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(kernel.rotation_log(*a), quat.to_rotation_vector(a),
                                   rtol=0, atol=1e-14)
        np.testing.assert_allclose(kernel.multiply(*a, *b), quat.multiply(a, b), rtol=0,
                                   atol=1e-15)


def test_the_reference_integrates_and_follows_as_in_numpy():
    for v, q, m in zip(rotation_vectors(100), unit_quaternions(100), unit_quaternions(100),
                       strict=True):
        p, delta = RNG.normal(size=3), np.concatenate((RNG.normal(size=3) * 1e-3, v * 1e-2))
        p1, q1 = kernel.integrate(p, q, delta)
        np.testing.assert_allclose(p1, p + delta[:3], rtol=0, atol=1e-15)
        np.testing.assert_allclose(q1, quat.multiply(quat.from_rotation_vector(delta[3:]), q),
                                   rtol=0, atol=1e-15)
        measured = p + RNG.normal(size=3) * RNG.choice([1e-3, 1.0])
        for window_m, window_rad in ((0.01, 0.05), (10.0, 4.0)):  # acting, and not
            p2, q2, moved = kernel.follow(p, q, measured, m, window_m, window_rad)
            want_p, want_q, want_moved = follow_in_numpy(p, q, measured, m, window_m,
                                                         window_rad)
            np.testing.assert_allclose(p2, want_p, rtol=0, atol=1e-15)
            np.testing.assert_allclose(q2, want_q, rtol=0, atol=1e-14)
            assert moved == want_moved


def follow_in_numpy(p, q, measured_p, measured_q, window_m, window_rad):
    """`TwistReference.follow` as it was written in numpy."""
    moved = False
    d = p - measured_p
    n = math.sqrt(d @ d)
    if n > window_m:
        p, moved = measured_p + d * (window_m / n), True
    r = quat.to_rotation_vector(quat.multiply(q, quat.conjugate(measured_q)))
    a = math.sqrt(r @ r)
    if a > window_rad:
        q = quat.multiply(quat.from_rotation_vector(r * (window_rad / a)), measured_q)
        moved = True
    return p, q, moved


def test_the_goal_shift_both_ways_and_the_goal_errors_are_the_numpy_formulas():
    attractors, goals = unit_quaternions(50), unit_quaternions(50)
    for a, g, q, near in zip(attractors, goals, unit_quaternions(50), unit_quaternions(50),
                             strict=True):
        frame = GoalFrame(np.concatenate((RNG.normal(size=3), a)),
                          np.concatenate((RNG.normal(size=3), g)))
        p = RNG.normal(size=3)
        r = quat.multiply(a, quat.conjugate(g))
        for hemisphere in (near, None):
            asked = frame.query(p, q, hemisphere)
            qs = quat.multiply(r, q)
            sign = -1.0 if qs @ (a if hemisphere is None else hemisphere) < 0.0 else 1.0
            assert asked.sign == sign
            np.testing.assert_allclose(asked.state, np.concatenate(
                (p + frame.attractor[:3] - frame.goal[:3], sign * qs)), rtol=0, atol=1e-15)
            answer = RNG.normal(size=7)
            qdot = quat.multiply(quat.conjugate(r), sign * answer[3:])
            np.testing.assert_allclose(asked.twist(answer), np.concatenate(
                (answer[:3], quat.angular_velocity_from_qdot(q, qdot))), rtol=0, atol=1e-14)
        goal = np.concatenate((RNG.normal(size=3), g))
        ep, eo = goal_errors(p, q, goal)
        assert ep == pytest.approx(np.linalg.norm(p - goal[:3]), rel=1e-15)
        assert eo == pytest.approx(float(quat.angle_between(q, g)), rel=1e-12, abs=1e-15)


def test_the_twist_clip_keeps_directions_and_caps_each_half():
    reference = TwistReference(Limits(linear_velocity=0.5, angular_velocity=1.0), 1e-3)
    for scale in (0.1, 10.0):
        twist = RNG.normal(size=6) * scale
        clipped = reference.clip_twist(twist)
        for half, vmax in ((slice(0, 3), 0.5), (slice(3, 6), 1.0)):
            n = np.linalg.norm(twist[half])
            want = twist[half] * min(1.0, vmax / n)
            np.testing.assert_allclose(clipped[half], want, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="a twist .* must be 6 values"):
        reference.clip_twist(np.zeros(3))


def test_the_compiled_callers_refuse_wrong_shapes_rather_than_read_past_them():
    frame = GoalFrame(np.array([0, 0, 0, 0, 0, 0, 1.0]), np.array([0, 0, 0, 0, 0, 0, 1.0]))
    with pytest.raises(ValueError, match="a tool position must be 3 values"):
        frame.query(np.zeros(2), np.array([0, 0, 0, 1.0]))
    with pytest.raises(ValueError, match="a skill velocity must be 7 values"):
        frame.query(np.zeros(3), np.array([0, 0, 0, 1.0])).twist(np.zeros(6))
    with pytest.raises(ValueError, match="a tool quaternion must be 4 values"):
        goal_errors(np.zeros(3), np.zeros(3), np.zeros(7))
    reference = TwistReference(Limits(), 1e-3)
    with pytest.raises(ValueError, match="a measured quaternion must be 4 values"):
        reference.follow(np.zeros(3), np.zeros(3), 0.01, 0.05)
    with pytest.raises(ValueError, match="a reference position must be 3 values"):
        reference.reset(np.zeros(4), np.array([0, 0, 0, 1.0]))
    # lists and other dtypes are taken as the numbers they hold
    asked = frame.query([0, 0, 0], [0, 0, 0, 1])
    np.testing.assert_array_equal(asked.state, [0, 0, 0, 0, 0, 0, 1.0])
    assert goal_errors([0, 0, 1], [0, 0, 0, 1], np.array([0, 0, 0, 0, 0, 0, 1.0]))[0] == 1.0


def test_a_robot_loads_the_compiled_kernels_when_it_is_made():
    """Numba's first call in a process takes about 0.4 s even from its cache: a Robot takes it
    when made, so that no tick does (the first execution of a simulator service stalled)."""
    probe = ("from sim import Simulation, Robot, _impedance_kernel as ik, _pose_kernel as pk\n"
             "with Simulation() as world:\n"
             "    Robot(world)\n"
             "    fns = (pk.clip_twist, pk.integrate, pk.follow, pk.pose_errors, ik.law,\n"
             "           ik.limit)\n"
             "    print(min(len(f.signatures) for f in fns))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-2000:]
    assert int(out.stdout.strip().splitlines()[-1]) >= 1
