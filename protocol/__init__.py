"""The wire protocol: key expressions, msgpack message schemas and error replies.

Everything a client and a service need to agree on lives here: keys, messages, the array
encoding, error codes and the Zenoh configuration. It depends on no torch, no PyBullet and
nothing else of ours; ``clients`` and ``services`` both import it. See ``docs/protocol.md``.
"""

from protocol.errors import ErrorCode, ProtocolError
from protocol.keys import DEFAULT_PREFIX, Keys
from protocol.messages import (
    MAX_BATCH,
    SCHEMA_VERSION,
    TrailingArray,
    decode,
    decode_array,
    encode,
    encode_array,
    encode_with_array,
    error_payload,
    parse_error,
)
from protocol.status import EXECUTION_TERMINAL, JOB_TERMINAL, ExecutionStatus, JobStatus

__all__ = [
    "DEFAULT_PREFIX",
    "EXECUTION_TERMINAL",
    "ErrorCode",
    "ExecutionStatus",
    "JOB_TERMINAL",
    "JobStatus",
    "Keys",
    "MAX_BATCH",
    "ProtocolError",
    "SCHEMA_VERSION",
    "TrailingArray",
    "decode",
    "decode_array",
    "encode",
    "encode_array",
    "encode_with_array",
    "error_payload",
    "parse_error",
]
