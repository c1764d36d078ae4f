"""The status words of the two long-running exchanges, as they travel on the wire.

An execution (``rsds/robot/<id>/goal/<gid>/...``) follows action semantics, ACCEPTED ->
EXECUTING -> SUCCEEDED | ABORTED | CANCELED; a training job (``rsds/train/<job>/progress``)
goes QUEUED -> RUNNING -> SUCCEEDED | FAILED | CANCELED. The simulator keeps its own
lifecycle (``sim.ExecutionStatus``, a library that knows no wire) and the simulator service
sends its value, which a test holds equal to this one (tests/protocol/test_status.py).
"""

from __future__ import annotations

import enum


class ExecutionStatus(str, enum.Enum):
    ACCEPTED = "accepted"
    EXECUTING = "executing"
    SUCCEEDED = "succeeded"
    ABORTED = "aborted"
    CANCELED = "canceled"


class JobStatus(str, enum.Enum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELED = "canceled"


# The statuses after which nothing more happens: the plain strings, to compare with a decoded
# message (a tuple, not a set: a str enum hashes by its name, not its value).
EXECUTION_TERMINAL = tuple(s.value for s in (ExecutionStatus.SUCCEEDED, ExecutionStatus.ABORTED,
                                             ExecutionStatus.CANCELED))
JOB_TERMINAL = tuple(s.value for s in (JobStatus.SUCCEEDED, JobStatus.FAILED,
                                       JobStatus.CANCELED))
