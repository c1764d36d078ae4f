"""The size cap of every message, per key (docs/protocol.md "Message size caps").

Two layers: every Zenoh link refuses a message over ``LINK_MAX_MESSAGE_BYTES``
(``transport/link/rx/max_message_size`` in protocol/zenoh.json5 and deploy/*.json5), and each
service refuses a request over its key's cap below before decoding it
(``services.runtime.payload_of``), with an error reply naming the cap. A cap is what the
largest valid message needs, with room: a velocity query of ``MAX_BATCH`` 7-dimensional float64
states is 560 kB; a model file or a set of demonstrations may be tens of MB.
"""

from __future__ import annotations

import functools

from protocol.errors import ErrorCode, ProtocolError
from protocol.messages import MAX_PAYLOAD_BYTES

KIB, MIB = 1024, 1024 * 1024
LINK_MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + MIB  # a whole model file and its framing

# The keys after the prefix, '*' one chunk; the first match wins; the last is the default.
CAPS: tuple[tuple[str, int], ...] = (
    ("skill/*/velocity", 1 * MIB),     # MAX_BATCH states of up to 7 float64 and the map
    ("skill/*/info", 4 * KIB),
    ("skill/*/demos", 4 * KIB),
    ("skills", 4 * KIB),
    ("model/*", MAX_PAYLOAD_BYTES),    # an .rsds file (put by the trainer)
    ("store/*", 4 * KIB),
    ("train", MAX_PAYLOAD_BYTES),      # demonstrations; the trainer's job limits come after
    ("train/*/progress", 4 * KIB),
    ("train/*/cancel", 4 * KIB),
    ("robot/*/execute", 16 * KIB),
    ("robot/**", 64 * KIB),            # goal shifts, cancels, pushes, reset, state, camera
    ("**", 64 * KIB),                  # anything else
)


def _matches(pattern: list[str], chunks: list[str]) -> bool:
    if not pattern:
        return not chunks
    if pattern[0] == "**":
        return True
    return bool(chunks) and pattern[0] in ("*", chunks[0]) and _matches(pattern[1:], chunks[1:])


@functools.lru_cache(maxsize=1024)
def cap_of(key: str) -> int:
    """The cap in bytes of a message on ``key``, a full key under any prefix (of one chunk or
    more: the shortest prefix after which a pattern matches is taken)."""
    chunks = key.split("/")
    for start in range(1, len(chunks)):
        for pattern, cap in CAPS[:-1]:
            if _matches(pattern.split("/"), chunks[start:]):
                return cap
    return CAPS[-1][1]


def check_size(key: str, size: int) -> None:
    """ProtocolError when ``size`` bytes exceed the cap of ``key``."""
    cap = cap_of(key)
    if size > cap:
        raise ProtocolError(ErrorCode.MALFORMED,
                            f"request of {size} bytes exceeds the {cap}-byte cap of {key} "
                            "(docs/protocol.md, message size caps)")
