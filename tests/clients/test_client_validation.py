"""Client-side checks that need no server: poses, arguments, timeouts, no service."""

import math

import numpy as np
import pytest

from clients import InvalidRequest, Pose, ServiceUnavailable, SkillClient


def test_pose_normalises_and_round_trips():
    pose = Pose((0.4, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0000001))
    assert math.isclose(np.linalg.norm(pose.orientation), 1.0, rel_tol=0, abs_tol=1e-15)
    np.testing.assert_allclose(Pose.from_array(pose.as_array()).as_array(), pose.as_array())


@pytest.mark.parametrize(
    "position, orientation, words",
    [
        ((0.4, 0.0), (0, 0, 0, 1), "3 position values"),
        ((0.4, 0.0, 0.3), (0, 0, 1), "4 quaternion values"),
        ((0.4, np.nan, 0.3), (0, 0, 0, 1), "NaN"),
        ((0.4, 0.0, 0.3), (0, 0, 0, 2), "unit quaternion"),
    ],
)
def test_bad_poses_are_refused(position, orientation, words):
    with pytest.raises(InvalidRequest, match=words):
        Pose(position, orientation)


def test_client_refuses_bad_arguments_and_reports_no_service(zenoh_env):
    with SkillClient(timeout=0.5) as client:
        with pytest.raises(InvalidRequest, match="invalid skill name"):
            client.velocity("a/b", [0.0] * 7)
        with pytest.raises(InvalidRequest, match="shape"):
            client.velocity("geodesic", np.zeros((2, 2, 7)))
        with pytest.raises(InvalidRequest, match="numeric"):
            client.velocity("geodesic", ["x"] * 7)
        with pytest.raises(InvalidRequest, match="timeout"):
            client.velocity("geodesic", [0.0] * 7, timeout=-1)
        with pytest.raises(InvalidRequest, match="3 finite"):
            client.perturb(force=(1.0, np.inf, 0.0))
        with pytest.raises(ServiceUnavailable):
            client.velocity("geodesic", [0.5, 0, 0.4, 1, 0, 0, 0])
        with pytest.raises(ServiceUnavailable):
            client.velocity_with_version("geodesic", [0.5, 0, 0.4, 1, 0, 0, 0])
        with pytest.raises(ServiceUnavailable, match="skill_server"):
            client.wait_for(timeout=0.3)
    with pytest.raises(InvalidRequest, match="timeout"):
        SkillClient(timeout=0)


def _rotate(q, v):
    """v rotated by the unit quaternion q = (x, y, z, w)."""
    u, w = np.asarray(q[:3]), q[3]
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_default_orientation_is_the_hand_pointing_down_not_the_identity():
    pose = Pose((0.4, 0.0, 0.3))
    assert pose.orientation == Pose.HAND_DOWN == (1.0, 0.0, 0.0, 0.0)
    z = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(_rotate(pose.orientation, z), -z, atol=1e-15)  # half turn about x
    np.testing.assert_allclose(_rotate(pose.orientation, [1.0, 0, 0]), [1.0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(_rotate(Pose.IDENTITY_ORIENTATION, z), z)
    assert Pose((0.4, 0.0, 0.3), Pose.IDENTITY_ORIENTATION).as_array()[3:].tolist() == [0, 0, 0, 1]
