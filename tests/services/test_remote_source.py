"""The simulator's velocity source over Zenoh (`services.sim.remote_source`), against a real
Zenoh queryable in this process that answers as the skill server does; the whole service is
tested in test_sim_service.py."""

from __future__ import annotations

import numpy as np
import pytest
import zenoh

from protocol import ErrorCode, Keys, decode, decode_array, encode_with_array, error_payload
from protocol.config import key_prefix, zenoh_config
from services.sim.remote_source import RemoteVelocitySource
from tests.conftest import wait_until

X = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])


def test_replies_are_read_in_order_across_model_versions_and_bad_replies_are_missing(zenoh_env):
    keys = Keys(key_prefix())
    answer = {"version": 1, "mode": "ok"}

    def velocity(query):
        x = decode_array(decode(query.payload.to_bytes())["x"], "x")
        payload = encode_with_array({"skill": "s", "model_version": answer["version"]}, "xdot",
                                    np.ascontiguousarray(-x))
        if answer["mode"] == "cut":  # the checked head, but 8 bytes short
            payload = payload[:-8]
        if answer["mode"] == "error":
            query.reply_err(error_payload(ErrorCode.INVALID_ARGUMENT, "state 0 is not unit"))
            return
        query.reply(query.key_expr, payload)

    with zenoh.open(zenoh_config(role="service")) as server, \
            zenoh.open(zenoh_config(role="client")) as session:
        queryable = server.declare_queryable(keys.velocity("s"), velocity)
        source = RemoteVelocitySource(session, keys, "s", timeout=2.0)

        def ask(x):
            source.submit(x)
            return source.poll(2.0)

        wait_until(lambda: ask(X) is not None, 10.0, what="a velocity reply")
        for i in range(5):  # after the first, through the checked head: only the data changes
            np.testing.assert_array_equal(ask(X * i), -X * i)
            assert source.model_version == 1
        assert source._tail._shape == (1, 7)
        for i in range(3):  # pipelined: three in flight, taken in the order asked
            source.submit(X * i)
        assert [source.poll_next(2.0)[0] for _ in range(3)] == [-0.0, -X[0], -2 * X[0]]
        answer["version"] = 2  # a hot swap: a new head, decoded in full and then kept
        np.testing.assert_array_equal(ask(X), -X)
        assert source.model_version == 2
        np.testing.assert_array_equal(ask(2 * X), -2 * X)
        assert source.model_version == 2
        answer["mode"] = "cut"
        assert ask(X) is None and "unreadable velocity reply" in source.last_error
        answer["mode"] = "error"
        assert ask(X) is None and source.last_error == "skill server: [invalid_argument] " \
            "state 0 is not unit"
        source.close()
        source.close()  # idempotent
        with pytest.raises(zenoh.ZError):  # its querier is gone
            source.submit(X)
        queryable.undeclare()
