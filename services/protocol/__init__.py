"""The wire protocol: key expressions, msgpack message schemas and error replies.

Everything a client needs to talk to the services lives here, with no dependency on torch,
PyBullet or the services themselves (``clients -> services.protocol`` is the only arrow into
``services``). See ``docs/protocol.md``.
"""

from services.protocol.errors import ErrorCode, ProtocolError
from services.protocol.keys import Keys, DEFAULT_PREFIX
from services.protocol.messages import (
    SCHEMA_VERSION,
    MAX_BATCH,
    decode,
    decode_array,
    encode,
    encode_array,
    encode_with_array,
    error_payload,
    parse_error,
)

__all__ = [
    "DEFAULT_PREFIX",
    "ErrorCode",
    "Keys",
    "MAX_BATCH",
    "ProtocolError",
    "SCHEMA_VERSION",
    "decode",
    "decode_array",
    "encode",
    "encode_array",
    "encode_with_array",
    "error_payload",
    "parse_error",
]
