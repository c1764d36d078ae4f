"""The wire's status words: the simulator's lifecycle maps onto them one to one, the trainer's
job files use them, and the terminal sets are the ones a client waits for."""

from __future__ import annotations

import sim
from protocol import EXECUTION_TERMINAL, JOB_TERMINAL, ExecutionStatus, JobStatus
from services.trainer import jobs


def test_every_simulator_status_is_a_wire_status():
    assert [s.value for s in sim.ExecutionStatus] == [s.value for s in ExecutionStatus]
    assert sorted(s.value for s in sim.ExecutionStatus if s.terminal) == sorted(EXECUTION_TERMINAL)


def test_job_files_use_the_wire_words():
    assert (jobs.QUEUED, jobs.RUNNING, jobs.SUCCEEDED, jobs.FAILED, jobs.CANCELED) == tuple(
        s.value for s in JobStatus)
    assert jobs.TERMINAL == JOB_TERMINAL == ("succeeded", "failed", "canceled")
    assert "succeeded" in JOB_TERMINAL and "running" not in JOB_TERMINAL
