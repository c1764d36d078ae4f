"""Value checks shared by the model hyper-parameters (``rsds.HYPER_SCHEMA``) and the training
settings (``training.TrainSettings``): each returns the reason a value is refused, or None."""

from __future__ import annotations

import math
from typing import Any, Callable

Check = Callable[[Any], "str | None"]


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def int_in(lo: int, hi: int) -> Check:
    return lambda v: None if _is_int(v) and lo <= v <= hi else \
        f"must be an integer in [{lo}, {hi}]"


def number_in(lo: float, hi: float, *, open_low: bool = True) -> Check:
    """A finite number in (lo, hi] (or [lo, hi] with open_low=False)."""
    def check(v):
        if _is_number(v) and (lo < v if open_low else lo <= v) and v <= hi:
            return None
        return f"must be a number in {'(' if open_low else '['}{lo:g}, {hi:g}]"
    return check


def optional(check: Check) -> Check:
    """``check``, or None (which stands for a default computed later); idempotent."""
    if getattr(check, "takes_none", False):
        return check

    def opt(v):
        reason = None if v is None else check(v)
        return None if reason is None else reason + " or None"
    opt.takes_none = True
    return opt


def one_of(choices) -> Check:
    choices = tuple(choices)
    return lambda v: None if v in choices else f"must be one of {', '.join(map(str, choices))}"


def boolean(v) -> str | None:
    return None if isinstance(v, bool) else "must be true or false"
