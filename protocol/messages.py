"""msgpack message schemas with a schema version; arrays as ``{dtype, shape, data}``.

Every payload is a msgpack map with ``"v": SCHEMA_VERSION``. Arrays travel as little-endian
raw bytes with their dtype and shape, never pickled. Decoding validates before it trusts:
a malformed payload raises :class:`ProtocolError` naming the problem.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import msgpack
import numpy as np

from protocol.errors import ErrorCode, ProtocolError

SCHEMA_VERSION = 1
MAX_BATCH = 10_000  # states per velocity query
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024  # a whole model file fits; anything bigger is refused

# dtypes allowed on the wire (little-endian); anything else is refused by name.
_DTYPES = {"<f8": np.float64, "<f4": np.float32, "<i8": np.int64, "<i4": np.int32, "|u1": np.uint8}


def encode_array(a: np.ndarray) -> dict:
    """Encode an array as ``{dtype, shape, data}`` (little-endian, C order)."""
    a = np.asarray(a)
    le = a.dtype.newbyteorder("<") if a.dtype.byteorder not in ("|", "<") else a.dtype
    a = np.ascontiguousarray(a, dtype=le)
    if a.dtype.str not in _DTYPES:
        raise ValueError(f"dtype {a.dtype} cannot travel; use one of {sorted(_DTYPES)}")
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def decode_array(obj: Any, field: str = "array") -> np.ndarray:
    """Decode ``{dtype, shape, data}``; raise ProtocolError(MALFORMED) naming the field."""
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.MALFORMED,
                            f"{field}: expected an array map {{dtype, shape, data}}")
    dtype, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
    if not isinstance(dtype, str) or dtype not in _DTYPES:  # a map would raise TypeError
        raise ProtocolError(
            ErrorCode.MALFORMED,
            f"{field}: dtype {dtype!r} not allowed; use one of {sorted(_DTYPES)}",
        )
    if (
        not isinstance(shape, (list, tuple))
        or len(shape) > 8
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)
    ):
        raise ProtocolError(ErrorCode.MALFORMED,
                            f"{field}: shape must be a list of non-negative ints")
    if not isinstance(data, (bytes, bytearray)):
        raise ProtocolError(ErrorCode.MALFORMED, f"{field}: data must be bytes")
    expected = math.prod(shape) * np.dtype(_DTYPES[dtype]).itemsize
    if len(data) != expected:
        raise ProtocolError(
            ErrorCode.MALFORMED,
            f"{field}: {len(data)} bytes do not fit dtype {dtype} and shape {list(shape)} "
            f"({expected} bytes)",
        )
    return np.frombuffer(data, dtype=_DTYPES[dtype]).reshape(shape)


def encode(msg: dict) -> bytes:
    """Pack a message map, adding the schema version."""
    return msgpack.packb({"v": SCHEMA_VERSION, **msg}, use_bin_type=True)


def encode_with_array(fields: dict, name: str, a: np.ndarray) -> bytes:
    """``encode({**fields, name: encode_array(a)})``, byte for byte, for a C-contiguous
    little-endian array: everything before the array's data is packed once per (fields, name,
    dtype, shape) and cached, so a 1 kHz velocity query or reply costs one concatenation.
    ``fields`` must be hashable values (str, int, float, bool)."""
    if not a.flags.c_contiguous or a.dtype.str not in _DTYPES:
        return encode({**fields, name: encode_array(a)})
    return _head(tuple(fields.items()), name, a.dtype.str, a.shape) + a.tobytes()


@functools.lru_cache(maxsize=512)
def _head(items: tuple, name: str, dtype: str, shape: tuple) -> bytes:
    empty = encode({**dict(items), name: {"dtype": dtype, "shape": list(shape), "data": b""}})
    assert empty.endswith(b"\xc4\x00")  # the data field comes last: a bin 8 of length 0
    size = math.prod(shape) * np.dtype(dtype).itemsize
    if size < 1 << 8:
        bin_head = b"\xc4" + size.to_bytes(1, "big")
    elif size < 1 << 16:
        bin_head = b"\xc5" + size.to_bytes(2, "big")
    else:
        bin_head = b"\xc6" + size.to_bytes(4, "big")
    return empty[:-2] + bin_head


class TrailingArray:
    """Reads the messages of a 1 kHz stream (velocity replies) without decoding each: once one
    message was decoded in full and checked (`remember`), a later one with the same bytes
    before its array's data and the same length differs from it only in that data, since those
    bytes fix every other field, the array's dtype and its shape (`read`). A message with
    another head (a new model version, another shape) is decoded in full again.

    For float64 arrays encoded last (``encode_with_array``); used by one thread."""

    def __init__(self, name: str):
        self.name = name  # the array's field
        self._head = b""
        self._shape: tuple = ()  # the shape the head was checked for (it holds it)

    def read(self, payload: bytes, shape: tuple) -> np.ndarray | None:
        """The array (of ``shape``, a writable copy) of a payload with the remembered head, or
        None: then decode the payload in full and `remember` it."""
        head = self._head
        if (shape == self._shape and len(payload) == len(head) + 8 * math.prod(shape)
                and payload.startswith(head)):
            return np.frombuffer(payload, np.float64, offset=len(head)).reshape(shape).copy()
        return None

    def remember(self, payload: bytes, shape: tuple) -> bool:
        """Keep the head of a payload that was decoded in full and checked, whose array has
        ``shape`` and dtype float64, if that array's data is the payload's last bytes: the same
        head with any other data then decodes to the same message with only the array changed
        (checked here with data that differs from the payload's at every byte). True if kept."""
        nbytes = 8 * math.prod(shape)
        if not nbytes or len(payload) <= nbytes:
            return False
        head = payload[:-nbytes]
        other = bytes(255 - b for b in payload[-nbytes:])
        try:
            probe = decode_array(decode(head + other)[self.name], self.name)
        except (ProtocolError, KeyError):
            return False
        if probe.dtype != np.float64 or probe.shape != tuple(shape) or probe.tobytes() != other:
            return False
        self._head, self._shape = head, tuple(shape)
        return True


def decode(payload: bytes | bytearray | memoryview, required: tuple[str, ...] = ()) -> dict:
    """Unpack and check a message map: msgpack, a map, our schema version, required fields."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(ErrorCode.MALFORMED, f"payload of {len(payload)} bytes is too large")
    try:
        msg = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types; all mean the same thing here
        raise ProtocolError(ErrorCode.MALFORMED,
                            f"payload is not valid msgpack ({type(exc).__name__})") from None
    if not isinstance(msg, dict):
        raise ProtocolError(ErrorCode.MALFORMED, "payload must be a msgpack map")
    v = msg.get("v")
    if v != SCHEMA_VERSION:
        raise ProtocolError(
            ErrorCode.UNSUPPORTED_VERSION,
            f"schema version {v!r} is not supported; this service speaks version {SCHEMA_VERSION}",
        )
    missing = [k for k in required if k not in msg]
    if missing:
        raise ProtocolError(ErrorCode.MALFORMED, f"missing field(s): {', '.join(missing)}")
    return msg


def error_payload(code: ErrorCode, message: str) -> bytes:
    """The payload of an error reply."""
    return encode({"code": ErrorCode(code).value, "message": message})


def parse_error(payload: bytes) -> tuple[str, str]:
    """(code, message) of an error reply; Zenoh's own errors (e.g. 'Timeout') map to codes too."""
    try:
        msg = msgpack.unpackb(bytes(payload), raw=False)
        if isinstance(msg, dict) and "code" in msg:
            return str(msg["code"]), str(msg.get("message", ""))
    except Exception:
        pass
    text = bytes(payload).decode("utf-8", "replace")
    if text.strip().lower() == "timeout":
        return ErrorCode.TIMEOUT.value, "the request timed out"
    return ErrorCode.INTERNAL.value, text


def get_float(msg: dict, field: str, *, default: float | None = None, low: float = -math.inf,
              high: float = math.inf) -> float:
    """A finite float field within [low, high], or ProtocolError(INVALID_ARGUMENT)."""
    value = msg.get(field, default)
    if value is None:
        raise ProtocolError(ErrorCode.MALFORMED, f"missing field: {field}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(ErrorCode.MALFORMED,
                            f"{field} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or not (low <= value <= high):
        raise ProtocolError(ErrorCode.INVALID_ARGUMENT,
                            f"{field}={value} must be finite and in [{low}, {high}]")
    return value


def get_str(msg: dict, field: str, default: str | None = None) -> str:
    value = msg.get(field, default)
    if not isinstance(value, str):
        raise ProtocolError(ErrorCode.MALFORMED, f"{field} must be a string")
    return value
