"""Argument types the command lines share."""

from __future__ import annotations

import argparse
import json


def key_value(text: str) -> tuple[str, object]:
    """KEY=VALUE of a ``--set`` option; VALUE is read as JSON (1, 0.5, true, null, "euler"),
    else kept as a string; the settings' own checks say whether the key and the value are
    valid."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value
