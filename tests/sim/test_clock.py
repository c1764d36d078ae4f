"""The REALTIME pacer: steady 1 kHz wall time, no catch-up burst after a stall."""

from __future__ import annotations

import time

import pytest

from sim import Pacer

PERIOD = 1e-3  # s
SLACK = 0.15  # s, scheduling jitter allowed on a shared machine


def test_paces_at_its_period():
    pacer = Pacer(PERIOD)
    t0 = time.monotonic()
    pacer.start()
    for _ in range(50):
        pacer.wait()
    elapsed = time.monotonic() - t0
    assert 50 * PERIOD <= elapsed < 50 * PERIOD + SLACK


def test_reanchors_after_a_stall_instead_of_bursting():
    pacer = Pacer(PERIOD, max_lag_s=0.05)
    pacer.start()
    pacer.wait()
    time.sleep(0.2)  # a stall far beyond max_lag_s
    pacer.wait()
    assert pacer.overruns == 1
    t0 = time.monotonic()
    for _ in range(20):
        pacer.wait()
    assert time.monotonic() - t0 >= 19 * PERIOD  # paced again, not a burst


def test_bad_period_is_refused():
    with pytest.raises(ValueError):
        Pacer(0.0)
