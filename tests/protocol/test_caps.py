"""Message size caps (protocol/caps.py): the table, and the link cap in every config file."""

from __future__ import annotations

import os

import pytest

from protocol import Keys
from protocol.caps import CAPS, LINK_MAX_MESSAGE_BYTES, cap_of, check_size
from protocol.config import zenoh_config
from protocol.errors import ProtocolError
from protocol.messages import MAX_BATCH
from tests.conftest import REPO
from tests.network.cell import make_cell

LARGEST_VELOCITY_QUERY = MAX_BATCH * 7 * 8 + 1024  # bytes: float64 pose states and the map


@pytest.mark.parametrize("prefix", ["rsds", "lab/cell2"])
def test_every_key_has_its_cap(prefix):
    k = Keys(prefix)
    assert cap_of(k.velocity("train")) >= LARGEST_VELOCITY_QUERY  # a skill named like a key
    assert cap_of(k.model("grasp")) == cap_of(k.train()) == LINK_MAX_MESSAGE_BYTES - 1024 ** 2
    assert cap_of(k.info("grasp")) == cap_of(k.skills()) == cap_of(k.train_cancel("j")) == 4096
    assert cap_of(k.demos("grasp")) == 4096
    assert cap_of(k.robot("panda", "execute")) == 16 * 1024
    assert cap_of(k.goal("panda", "g", "shift")) == 64 * 1024
    assert cap_of(f"{prefix}/unknown/thing") == CAPS[-1][1]


def test_over_the_cap_is_refused_naming_it():
    key = Keys().skills()
    check_size(key, 4096)
    with pytest.raises(ProtocolError, match=r"4097 bytes exceeds the 4096-byte cap of rsds/skills"):
        check_size(key, 4097)


def test_every_config_file_caps_link_messages(tmp_path, monkeypatch):
    cell = make_cell(tmp_path / "cell", "a=127.0.0.1")
    monkeypatch.setenv("RSDS_CELL_DIR", str(cell / "a"))
    files = [REPO / "protocol/zenoh.json5", *sorted((REPO / "deploy").rglob("*.json5"))]
    checked = 0
    for path in files:
        if path.name == "access_control.json5":
            continue
        role = "router" if "router" in path.name else "service"
        conf = zenoh_config(role=role, path=path)
        assert int(conf.get_json("transport/link/rx/max_message_size")) \
            == LINK_MAX_MESSAGE_BYTES, path
        checked += 1
    assert checked == 4 and os.environ["RSDS_CELL_DIR"]
