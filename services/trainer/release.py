"""What the trainer puts on the network: job progress, and each new model once it is stored."""

from __future__ import annotations

import logging
from pathlib import Path

from protocol import encode
from services.model_store import ModelStore
from services.runtime import MSGPACK, Service
from services.trainer.board import Job

log = logging.getLogger("rsds.trainer")


class Publisher:
    """Puts on one service session."""

    def __init__(self, service: Service):
        self._service = service

    def progress(self, job: Job) -> None:
        """Put ``job``'s progress message on its progress key."""
        service = self._service
        try:
            service.session.put(service.keys.train_progress(job.id), encode(job.progress()),
                                encoding=MSGPACK)
        except Exception:  # the session is closing
            log.debug("could not publish progress of %s", job.id, exc_info=True)

    def release(self, store: ModelStore, skill: str, model) -> tuple[int, Path]:
        """Store ``model`` as the next version of ``skill`` and publish the stored file's
        bytes; return (version, path)."""
        import models

        model.metadata["skill"] = skill

        def file_bytes(version: int) -> bytes:  # the version is written inside the file too
            model.metadata["version"] = version
            return models.model_to_bytes(model)

        version, path = store.install(skill, file_bytes)
        self._service.session.put(self._service.keys.model(skill), path.read_bytes())
        return version, path
