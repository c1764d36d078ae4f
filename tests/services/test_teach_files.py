"""Recordings without velocities at the trainer's boundaries: the demonstration file (times and
metadata) and the train request (times or a rate; the trainer preprocesses). No processes."""

from __future__ import annotations

import numpy as np
import pytest

from protocol import ProtocolError, encode_array
from services.trainer.demofile import DemoFileError, load_demos, read_metadata, save_demos
from services.trainer.validation import check_submission

POSE = {"type": "product", "factors": [{"type": "euclidean", "dim": 3},
                                       {"type": "sphere", "dim": 3}]}
QUICK = {"epochs": 5}


def recording(shift=0.0, n=30):
    t = np.arange(n) * 0.1
    s = np.clip(t / t[-1], 0, 1)
    a = 0.5 * np.pi * s  # a quarter turn about z, while moving 10 cm
    x = np.stack([0.4 + 0.1 * s + shift, 0 * s, 0.3 + 0 * s, 0 * s, 0 * s, np.sin(a / 2),
                  np.cos(a / 2)], axis=1)
    return x, t


def test_file_keeps_times_and_metadata(tmp_path):
    path = save_demos(tmp_path / "r.npz", POSE, [recording(), recording(0.01)],
                      metadata={"robot": "panda", "rate_hz": 10.0, "task": "t"})
    manifold, demos = load_demos(path)
    assert manifold == POSE and len(demos) == 2
    x, t = demos[0]
    assert t.ndim == 1 and len(t) == len(x)
    assert read_metadata(path) == {"robot": "panda", "rate_hz": 10.0, "task": "t"}


def test_file_with_both_velocities_and_times_is_refused(tmp_path):
    x, t = recording()
    path = tmp_path / "both.npz"
    with open(path, "wb") as f:
        np.savez(f, manifold=np.array('{"type": "euclidean", "dim": 7}'), positions_0=x,
                 velocities_0=x, times_0=t)
    with pytest.raises(DemoFileError, match="both velocities and times"):
        load_demos(path)


def msg(demos):
    return {"skill": "taught", "manifold": POSE, "demos": demos, "settings": QUICK}


def test_train_request_with_times_or_a_rate_gets_velocities():
    (x0, t0), (x1, _) = recording(), recording(0.01)
    sub = check_submission(msg([{"positions": encode_array(x0), "times": encode_array(t0)},
                                {"positions": encode_array(x1), "rate_hz": 10.0}]))
    assert len(sub.demos) == 2
    for x, v in sub.demos:
        np.testing.assert_allclose(x[-1], sub.demos[0][0][-1])  # one common end
        assert np.allclose(v[-1], 0) and np.abs(v[:-1, :3]).max() > 0.01


@pytest.mark.parametrize("demos, match", [
    (lambda x, t: [{"positions": encode_array(x), "times": encode_array(t)},
                   {"positions": encode_array(x), "velocities": encode_array(x)}],
     "velocities for every demonstration or for none"),
    (lambda x, t: [{"positions": encode_array(np.where(x > 0.45, np.nan, x)),
                    "times": encode_array(t)}], "demonstration 0: .*NaN"),
    (lambda x, t: [{"positions": encode_array(x[:1]), "times": encode_array(t[:1])}],
     "demonstration 0: 1 sample"),
    (lambda x, t: [{"positions": encode_array(x), "rate_hz": -1}], r"demos\[0\].rate_hz"),
    (lambda x, t: [{"positions": encode_array(x), "times": encode_array(t)},
                   {"positions": encode_array(x + np.r_[0.2, 0, 0, 0, 0, 0, 0]),
                    "times": encode_array(t)},
                   {"positions": encode_array(x), "times": encode_array(t)}],
     "demonstration 1: inconsistent end"),
])
def test_bad_recordings_are_refused_by_name(demos, match):
    x, t = recording()
    with pytest.raises(ProtocolError, match=match):
        check_submission(msg(demos(x, t)))
