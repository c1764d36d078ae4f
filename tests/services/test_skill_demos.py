"""Where a skill server finds a skill's demonstrations (services/skill_server/demos.py), on
files: beside its model file, thinned for the wire, and a bad file costs nothing but them."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from protocol import ProtocolError
from services.skill_server.demos import MAX_POINTS, Demonstrations, beside, thin
from services.trainer.demofile import save_demos

SPEC = {"type": "product", "factors": [{"type": "euclidean", "dim": 3},
                                       {"type": "sphere", "dim": 3}]}


def _skill(source, name="s", version=1):
    return SimpleNamespace(name=name, version=version, source=str(source), ambient_dim=7)


def _demo(n):
    x = np.zeros((n, 7))
    x[:, 0] = np.linspace(0.0, 1.0, n)
    x[:, 6] = 1.0
    return x, np.linspace(0.0, 1.0, n)


def test_a_demonstration_file_beside_the_model_file_is_found(tmp_path):
    (tmp_path / "s.rsds").write_bytes(b"")
    assert beside(str(tmp_path / "s.rsds")) is None  # none yet
    save_demos(tmp_path / "s_demos.npz", SPEC, [_demo(5), _demo(MAX_POINTS * 3)])
    assert beside(str(tmp_path / "s.rsds")) == tmp_path / "s_demos.npz"
    assert beside("rsds/model/s") is None and beside("built in") is None
    demos = Demonstrations().of(_skill(tmp_path / "s.rsds"))
    assert [len(d) for d in demos] == [5, MAX_POINTS]
    np.testing.assert_array_equal(demos[1][[0, -1]], _demo(MAX_POINTS * 3)[0][[0, -1]])


def test_thinning_keeps_the_ends_and_the_order():
    x = np.arange(1000.0)[:, None]
    t = thin(x, 7)
    assert len(t) == 7 and t[0, 0] == 0 and t[-1, 0] == 999 and np.all(np.diff(t[:, 0]) > 0)
    assert thin(x[:3], 7) is not None and len(thin(x[:3], 7)) == 3


def test_a_bad_file_beside_a_model_means_no_demonstrations(tmp_path):
    (tmp_path / "s_demos.npz").write_bytes(b"not an archive")
    demos = Demonstrations()
    skill = _skill(tmp_path / "s.rsds")
    assert demos.of(skill) == []
    with pytest.raises(ProtocolError, match="not known to this server"):
        demos.reply(skill)
