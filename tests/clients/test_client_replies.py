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
from clients.errors import error_for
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
