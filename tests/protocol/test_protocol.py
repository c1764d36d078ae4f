"""Protocol: round trips and refusals, without a network."""

import msgpack
import numpy as np
import pytest

from protocol import (
    DEFAULT_PREFIX,
    SCHEMA_VERSION,
    ErrorCode,
    Keys,
    ProtocolError,
    TrailingArray,
    decode,
    decode_array,
    encode,
    encode_array,
    encode_with_array,
    error_payload,
    parse_error,
)
from protocol.config import key_prefix


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int64, np.uint8])
@pytest.mark.parametrize("shape", [(0,), (3,), (5, 7), (2, 3, 4)])
def test_array_round_trip(dtype, shape):
    a = (np.arange(int(np.prod(shape))) % 250).astype(dtype).reshape(shape)
    b = decode_array(decode(encode({"a": encode_array(a)}))["a"])
    assert b.dtype == a.dtype and b.shape == a.shape
    np.testing.assert_array_equal(a, b)


def test_big_endian_input_travels_little_endian():
    a = np.arange(4, dtype=">f8")
    wire = encode_array(a)
    assert wire["dtype"] == "<f8"
    np.testing.assert_array_equal(decode_array(wire), a)


def test_message_carries_schema_version():
    assert msgpack.unpackb(encode({"x": 1}))["v"] == SCHEMA_VERSION


@pytest.mark.parametrize(
    "payload, code, words",
    [
        (b"\xc1\xff not msgpack", ErrorCode.MALFORMED, "msgpack"),
        (msgpack.packb([1, 2, 3]), ErrorCode.MALFORMED, "map"),
        (msgpack.packb({"x": 1}), ErrorCode.UNSUPPORTED_VERSION, "version None"),
        (msgpack.packb({"v": 99}), ErrorCode.UNSUPPORTED_VERSION, "version 99"),
        (msgpack.packb({"v": SCHEMA_VERSION}), ErrorCode.MALFORMED, "missing field(s): x"),
    ],
)
def test_decode_refuses_with_reason(payload, code, words):
    with pytest.raises(ProtocolError) as err:
        decode(payload, required=("x",))
    assert err.value.code == code
    assert words in err.value.message


@pytest.mark.parametrize(
    "obj, words",
    [
        ("nope", "array map"),
        ({"dtype": "object", "shape": [1], "data": b"x"}, "not allowed"),
        ({"dtype": "<f8", "shape": [-1], "data": b""}, "non-negative"),
        ({"dtype": "<f8", "shape": [2], "data": b"\0" * 8}, "do not fit"),
        ({"dtype": "<f8", "shape": [1], "data": "text"}, "bytes"),
    ],
)
def test_decode_array_refuses_with_reason(obj, words):
    with pytest.raises(ProtocolError) as err:
        decode_array(obj, "x")
    assert err.value.code == ErrorCode.MALFORMED
    assert words in err.value.message and "x:" in err.value.message


def test_error_payload_round_trip():
    payload = error_payload(ErrorCode.NOT_FOUND, "no such skill")
    assert parse_error(payload) == ("not_found", "no such skill")
    assert parse_error(b"Timeout")[0] == "timeout"


def test_keys_reject_wildcards_and_slashes():
    keys = Keys("rsds")
    assert keys.velocity("geodesic") == "rsds/skill/geodesic/velocity"
    assert keys.name_at(keys.velocity("grasp_1"), 1) == "grasp_1"
    for bad in ["", "a/b", "*", "**", "a$b", "-x", "x" * 65]:
        with pytest.raises(ValueError):
            keys.velocity(bad)
    with pytest.raises(ValueError):
        Keys("rsds/*")


def test_robot_keys_are_the_documented_leaves_only():
    keys = Keys("rsds")
    assert keys.robot("panda", "execute") == "rsds/robot/panda/execute"
    assert keys.goal("panda", "g1", "shift") == "rsds/robot/panda/goal/g1/shift"
    assert keys.goal_any("panda", "result") == "rsds/robot/panda/goal/*/result"
    for call in (lambda: keys.robot("panda", "executee"), lambda: keys.goal("panda", "g", "state"),
                 lambda: keys.goal_any("panda", "*")):
        with pytest.raises(ValueError, match="unknown key"):
            call()


def test_alive_keys_are_read_back_by_position_under_any_prefix(monkeypatch):
    keys = Keys("lab/arm1")  # a prefix of two chunks
    key = keys.alive("skill_server", "abc")
    assert key == "lab/arm1/alive/skill_server/abc"
    assert (keys.name_at(key, 1), keys.name_at(key, 2)) == ("skill_server", "abc")
    monkeypatch.delenv("RSDS_PREFIX", raising=False)
    assert key_prefix() == DEFAULT_PREFIX == Keys().prefix
    monkeypatch.setenv("RSDS_PREFIX", "lab")
    assert key_prefix() == "lab"


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.uint8])
@pytest.mark.parametrize("shape", [(1, 7), (3,), (0, 7), (40, 7), (10_000, 7)])  # bin 8, 16 and 32
def test_encode_with_array_is_encode_byte_for_byte(dtype, shape):
    a = np.random.default_rng(0).uniform(0, 100, size=shape).astype(dtype)
    fields = {"skill": "grasp", "model_version": 3}
    for _ in range(2):  # the second call uses the cached head
        assert encode_with_array(fields, "xdot", a) == encode({**fields, "xdot": encode_array(a)})
        assert encode_with_array({}, "x", a) == encode({"x": encode_array(a)})
    view = np.arange(14.0).reshape(2, 7)[:, ::2]  # not contiguous: the general path
    assert encode_with_array({}, "x", view) == encode({"x": encode_array(view)})


def test_a_trailing_array_is_read_without_decoding_only_under_the_checked_head():
    fields = {"skill": "grasp", "model_version": 3}
    a = np.arange(7.0).reshape(1, 7)
    tail = TrailingArray("xdot")
    first = encode_with_array(fields, "xdot", a)
    assert tail.read(first, (1, 7)) is None  # nothing checked yet: decode it in full
    assert tail.remember(first, (1, 7))
    later = encode_with_array(fields, "xdot", -2 * a)
    got = tail.read(later, (1, 7))
    np.testing.assert_array_equal(got, -2 * a)
    assert got.flags.writeable and got.shape == (1, 7)
    # another model version, another shape, a cut or a longer payload: decode in full
    assert tail.read(encode_with_array({**fields, "model_version": 4}, "xdot", a), (1, 7)) is None
    assert tail.read(encode_with_array(fields, "xdot", np.zeros((2, 7))), (2, 7)) is None
    assert tail.read(later[:-8], (1, 7)) is None and tail.read(later + b"\0" * 8, (1, 7)) is None
    # heads that must not be kept: the array is not the last field, or is not float64
    arr = encode_array(a)
    not_last = encode({"xdot": arr, "skill": "grasp"})
    assert not TrailingArray("xdot").remember(not_last, (1, 7))
    f32 = encode_with_array(fields, "xdot", np.zeros((1, 14), np.float32))
    assert not TrailingArray("xdot").remember(f32, (1, 7))  # the 56 bytes of 14 float32s
    assert not TrailingArray("xdot").remember(first, (1, 6))  # the shape it was asked for
