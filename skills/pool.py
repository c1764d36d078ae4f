"""The study's worker processes, which die with the study.

This module imports nothing heavy on purpose: a spawned worker imports it to run the pool's
initializer, and that must arm PR_SET_PDEATHSIG at once, not after the seconds it takes to
import torch (a study killed meanwhile would leave its workers training).
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import signal
from concurrent.futures import ProcessPoolExecutor


def process_pool(jobs: int) -> ProcessPoolExecutor:
    """``jobs`` fresh (spawned, so no torch state is inherited) processes, each killed when
    the process that made the pool dies."""
    return ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"),
                               initializer=_exit_with_parent)


def _exit_with_parent() -> None:
    """Pool initializer: a worker is killed when the study's process dies (PR_SET_PDEATHSIG),
    so that stopping ``rsds eval lasa`` with any signal never leaves training running."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: Ctrl-C still reaches the whole group
        pass
