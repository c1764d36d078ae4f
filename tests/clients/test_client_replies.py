"""The client's reading of replies, against real Zenoh queryables in this process that answer
as the services do (the services' own behaviour is tested in tests/services)."""

from __future__ import annotations

import numpy as np
import pytest
import zenoh

from clients import (
    RemoteError,
    RequestTimeout,
    ServiceUnavailable,
    SkillClient,
    SkillNotFound,
    VersionedVelocity,
)
from clients.errors import RSDSError, error_for
from protocol import ErrorCode, Keys, decode, decode_array, encode_with_array, error_payload
from protocol.config import key_prefix, zenoh_config
from tests.conftest import wait_until

MODEL_VERSION = 7


@pytest.fixture
def service(zenoh_env):
    """A peer session with a velocity queryable (xdot = -x, at MODEL_VERSION), one skill that
    answers not_found and a liveliness token, as a skill server declares them."""
    keys = Keys(key_prefix())

    def velocity(query):
        x = decode_array(decode(query.payload.to_bytes())["x"], "x")
        fields = {"skill": "geodesic", "model_version": MODEL_VERSION}
        query.reply(query.key_expr, encode_with_array(fields, "xdot", np.ascontiguousarray(-x)))

    def missing(query):
        query.reply_err(error_payload(ErrorCode.NOT_FOUND, "no skill 'gone'; hosted: geodesic"))

    with zenoh.open(zenoh_config(role="service")) as session:
        handles = [session.declare_queryable(keys.velocity("geodesic"), velocity),
                   session.declare_queryable(keys.velocity("gone"), missing),
                   session.liveliness().declare_token(keys.alive("skill_server", "abc123"))]
        yield keys
        for handle in handles:
            handle.undeclare()


def test_velocity_is_an_array_and_velocity_with_version_says_the_version(service):
    x = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])
    with SkillClient(timeout=5.0) as client:
        client.wait_for(timeout=10.0)
        (xdot,) = wait_until(lambda: _velocity_or_none(client, x), 10.0, what="a velocity reply")
        assert isinstance(xdot, np.ndarray) and xdot.shape == x.shape
        np.testing.assert_array_equal(xdot, -x)
        reply = client.velocity_with_version("geodesic", np.stack([x, 2 * x]))
        assert isinstance(reply, VersionedVelocity) and reply.model_version == MODEL_VERSION
        np.testing.assert_array_equal(reply.xdot, -np.stack([x, 2 * x]))
        with pytest.raises(SkillNotFound, match=r"\[not_found\] no skill 'gone'"):
            client.velocity("gone", x)
        assert client.services() == {"skill_server": ["abc123"]}


def _velocity_or_none(client, x) -> tuple | None:
    try:
        return (client.velocity("geodesic", x),)
    except ServiceUnavailable:  # the queryable is not known to the client yet
        return None


def test_every_protocol_error_code_has_its_exception():
    for code in ErrorCode:
        assert isinstance(error_for(code.value, "why"), Exception)
    assert isinstance(error_for(ErrorCode.TIMEOUT.value, ""), RequestTimeout)
    assert isinstance(error_for(ErrorCode.INTERNAL.value, ""), RemoteError)
    unknown = error_for("quota_exceeded", "a code of a newer service")
    assert type(unknown) is RemoteError and "[quota_exceeded]" in str(unknown)


def test_a_repeated_velocity_call_reads_new_versions_and_refuses_bad_replies(zenoh_env):
    """The client reuses a declared querier and the checked head of the last reply; a new
    model version, a new shape or a malformed reply must still be read (or refused) in full."""
    keys = Keys(key_prefix())
    answer = {"version": 1, "bad": False}

    def velocity(query):
        x = decode_array(decode(query.payload.to_bytes())["x"], "x")
        if answer["bad"]:  # a reply whose head is the cached one but whose length is not
            payload = encode_with_array({"skill": "s", "model_version": 1}, "xdot",
                                        np.ascontiguousarray(-x))
            query.reply(query.key_expr, payload[:-8])
            return
        fields = {"skill": "s", "model_version": answer["version"]}
        query.reply(query.key_expr, encode_with_array(fields, "xdot", np.ascontiguousarray(-x)))

    x = np.array([0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0])
    with zenoh.open(zenoh_config(role="service")) as session:
        queryable = session.declare_queryable(keys.velocity("s"), velocity)
        with SkillClient(timeout=5.0) as client:
            wait_until(lambda: _velocity_or_none_of(client, "s", x), 10.0, what="a reply")
            for i in range(5):  # the cached path: the data changes, the head does not
                np.testing.assert_array_equal(client.velocity("s", x * i), -x * i)
            assert client._velocity_calls["s"]._tail._shape == (1, 7)  # the checked head is kept
            answer["version"] = 2
            reply = client.velocity_with_version("s", x)
            assert reply.model_version == 2 and reply.xdot.flags.writeable
            both = client.velocity_with_version("s", np.stack([x, x]))
            assert both.xdot.shape == (2, 7) and both.model_version == 2
            answer["bad"] = True
            with pytest.raises(RSDSError, match="unreadable reply"):
                client.velocity("s", x)
            assert len(client._transport._queriers) == 1  # one key, one timeout: one querier
        queryable.undeclare()


def _velocity_or_none_of(client, name, x) -> tuple | None:
    try:
        return (client.velocity(name, x),)
    except ServiceUnavailable:
        return None
