"""A restarted trainer's first act: jobs a dead trainer left unfinished are failed, and their
folders say so (a client asking for such a job gets that answer)."""

from __future__ import annotations

from services.trainer import jobs as J
from services.trainer.board import Job, JobBoard


def recover(board: JobBoard) -> int:
    """Fail every unfinished job under the board's jobs folder; return how many."""
    failed = 0
    for folder in J.unfinished(board.jobs_root):
        status = J.read_status(folder) or {}
        try:
            spec = J.read_json(folder / J.JOB_FILE)
        except (OSError, ValueError):
            continue
        job = Job(folder.name, str(spec.get("skill", "")), folder, spec.get("settings", {}),
                  epoch=int(status.get("epoch") or 0), epochs=int(status.get("epochs") or 0))
        board.adopt(job)
        (folder / J.PID_FILE).unlink(missing_ok=True)
        with board.cond:
            board.finish(job, J.FAILED,
                         f"the trainer stopped while the job was {status.get('status', 'queued')}")
        failed += 1
    return failed
