"""Quaternion utilities, (x, y, z, w): properties, against scipy, and against finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim import quaternion as quat

ATOL = 1e-12  # exact identities, float64
FD_ATOL = 1e-7  # central differences with h = 1e-5 s
SEEDS = [0, 1, 2]


def random_quats(rng, n):
    return quat.normalize(rng.normal(size=(n, 4)))


@pytest.mark.parametrize("seed", SEEDS)
def test_product_matches_rotation_composition(seed):
    rng = np.random.default_rng(seed)
    a, b = random_quats(rng, 20), random_quats(rng, 20)
    expected = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_matrix()
    np.testing.assert_allclose(quat.to_matrix(quat.multiply(a, b)), expected, atol=ATOL)
    np.testing.assert_allclose(quat.to_matrix(a), Rotation.from_quat(a).as_matrix(), atol=ATOL)


@pytest.mark.parametrize("seed", SEEDS)
def test_batch_equals_items(seed):
    rng = np.random.default_rng(seed)
    a, b = random_quats(rng, 5), random_quats(rng, 5)
    v = rng.normal(size=(5, 3))
    for i in range(5):
        np.testing.assert_allclose(quat.multiply(a, b)[i], quat.multiply(a[i], b[i]), atol=ATOL)
        np.testing.assert_allclose(quat.from_rotation_vector(v)[i],
                                   quat.from_rotation_vector(v[i]), atol=ATOL)
        np.testing.assert_allclose(quat.to_rotation_vector(a)[i], quat.to_rotation_vector(a[i]),
                                   atol=ATOL)
        np.testing.assert_allclose(quat.angle_between(a, b)[i], quat.angle_between(a[i], b[i]),
                                   atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_conjugate_inverts_and_rotate_matches_matrix(seed):
    rng = np.random.default_rng(seed)
    q = random_quats(rng, 10)
    ident = np.broadcast_to(quat.IDENTITY, q.shape)
    np.testing.assert_allclose(quat.flip_to_hemisphere(quat.multiply(q, quat.conjugate(q)), ident),
                               ident, atol=ATOL)
    v = rng.normal(size=(10, 3))
    np.testing.assert_allclose(quat.rotate(q, v), np.einsum("nij,nj->ni", quat.to_matrix(q), v),
                               atol=ATOL)


@pytest.mark.parametrize("seed", SEEDS)
def test_matrix_and_rotation_vector_round_trips(seed):
    rng = np.random.default_rng(seed)
    q = quat.flip_to_hemisphere(random_quats(rng, 50), quat.IDENTITY)
    np.testing.assert_allclose(quat.from_matrix(quat.to_matrix(q)), q, atol=1e-10)
    np.testing.assert_allclose(quat.from_rotation_vector(quat.to_rotation_vector(q)), q, atol=1e-10)
    np.testing.assert_allclose(quat.to_rotation_vector(q), Rotation.from_quat(q).as_rotvec(),
                               atol=1e-10)
    tiny = np.array([1e-10, -2e-10, 3e-10])  # the small-angle branches
    np.testing.assert_allclose(quat.to_rotation_vector(quat.from_rotation_vector(tiny)), tiny,
                               atol=1e-20)


def test_hemisphere_flip():
    ref = np.array([0.0, 0.0, 0.0, 1.0])
    q = np.array([[0.1, 0.2, 0.3, -0.9], [0.1, 0.2, 0.3, 0.9]])
    flipped = quat.flip_to_hemisphere(q, ref)
    np.testing.assert_allclose(flipped[0], -q[0])
    np.testing.assert_allclose(flipped[1], q[1])
    assert np.all(flipped @ ref >= 0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_angular_velocity_and_qdot_are_inverse(seed):
    rng = np.random.default_rng(seed)
    q = random_quats(rng, 10)
    omega = rng.normal(size=(10, 3))
    qdot = quat.qdot_from_angular_velocity(q, omega)
    np.testing.assert_allclose(np.sum(qdot * q, axis=-1), 0.0, atol=ATOL)  # tangent to S^3
    np.testing.assert_allclose(quat.angular_velocity_from_qdot(q, qdot), omega, atol=ATOL)
    # The other way round, from an arbitrary tangent vector.
    u = rng.normal(size=(10, 4))
    u -= np.sum(u * q, axis=-1, keepdims=True) * q
    np.testing.assert_allclose(
        quat.qdot_from_angular_velocity(q, quat.angular_velocity_from_qdot(q, u)), u, atol=ATOL)
    # q and -q with qdot and -qdot are one motion: the same omega.
    np.testing.assert_allclose(quat.angular_velocity_from_qdot(-q, -qdot), omega, atol=ATOL)


@pytest.mark.parametrize("seed", SEEDS)
def test_against_finite_differences_of_a_rotation(seed):
    """q(t) = Exp(omega t) ⊗ q0 turns at the world-frame angular velocity omega."""
    rng = np.random.default_rng(seed)
    q0 = random_quats(rng, 1)[0]
    omega = rng.normal(size=3)
    h, t = 1e-5, 0.3
    q = lambda s: quat.integrate(q0, omega, s)  # noqa: E731
    fd = (q(t + h) - q(t - h)) / (2 * h)
    np.testing.assert_allclose(fd, quat.qdot_from_angular_velocity(q(t), omega), atol=FD_ATOL)
    np.testing.assert_allclose(quat.angular_velocity_from_qdot(q(t), fd), omega, atol=FD_ATOL)
    # Against scipy's rotation of the same motion, world frame.
    r = Rotation.from_rotvec(omega * t) * Rotation.from_quat(q0)
    np.testing.assert_allclose(quat.to_matrix(q(t)), r.as_matrix(), atol=1e-10)
