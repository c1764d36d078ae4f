"""Client-side pieces of teaching, without processes: recordings on the wire, guide paths."""

from __future__ import annotations

import numpy as np
import pytest

from clients import Demonstration, InvalidRequest
from clients.teach import _poses
from clients.training import demos_message
from protocol import decode_array

DOWN = [1.0, 0.0, 0.0, 0.0]


def test_recordings_travel_with_times_or_a_rate_and_no_velocities():
    x = np.tile([0.4, 0.0, 0.3, *DOWN], (5, 1))
    t = np.arange(5) * 0.1
    demo = Demonstration(t, x, 10.0, "panda")
    msg = demos_message([demo, (x, t), {"positions": x, "rate_hz": 10}])
    for m in msg[:2]:
        assert set(m) == {"positions", "times"}
        np.testing.assert_array_equal(decode_array(m["times"]), t)
    assert msg[2]["rate_hz"] == 10.0 and "velocities" not in msg[2]
    with pytest.raises(InvalidRequest, match="demonstration 0 needs positions"):
        demos_message([{"positions": x}])


def test_guide_poses_are_checked_before_they_travel():
    with pytest.raises(InvalidRequest, match=r"poses\[1\] orientation is not a unit"):
        _poses([[0.4, 0, 0.3, *DOWN], [0.4, 0, 0.3, 1, 1, 0, 0]])
    with pytest.raises(InvalidRequest, match="7 per pose"):
        _poses([[0.4, 0, 0.3]])
