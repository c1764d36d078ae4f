"""The model store's queryable: ``<prefix>/store/<skill>`` answers with the newest stored model
of a skill that loads; ``<prefix>/store/*`` with one reply a skill (what a skill server asks
when a trainer appears)."""

from __future__ import annotations

import hashlib
import logging

import zenoh

from protocol import ErrorCode, ProtocolError, encode
from protocol.keys import check_name
from services.model_store import ModelStore
from services.runtime import MSGPACK, QueryWorker, Service, error_of, finish

log = logging.getLogger("rsds.trainer")

CAPACITY = 256  # queued store queries (each may carry every stored skill)


class StoreQueryable(QueryWorker):
    """A query worker whose handler sends its own replies, several per query."""

    def __init__(self, service: Service, store: ModelStore):
        self._service = service
        self._store = store
        self._valid: dict[str, bool] = {}  # sha256 of a stored file -> whether it loads
        super().__init__(service.session, service.keys.model_fetch_any(), None,
                         capacity=CAPACITY)

    def _answer(self, query: zenoh.Query) -> None:
        try:
            self._fetch(query)
        except Exception as exc:  # a bad request or a bug must not kill the worker
            finish(query, error=error_of(exc, query))
            return
        query.drop()

    def _fetch(self, query: zenoh.Query) -> None:
        keys, store = self._service.keys, self._store
        name = keys.name_at(str(query.key_expr), 1)
        found = False
        for skill in store.skills() if name == "*" else [name]:
            newest = store.newest(skill, valid=self._loads) if is_name(skill) else None
            if newest is None:
                continue
            version, data = newest
            reply = {"skill": skill, "version": version, "model": data,
                     "trainer": self._service.instance}
            query.reply(keys.model_fetch(skill), encode(reply), encoding=MSGPACK)
            found = True
        if not found and name != "*":
            raise ProtocolError(ErrorCode.NOT_FOUND, f"no stored model for skill {name!r}; "
                                f"stored: {', '.join(store.skills()) or 'none'}")

    def _loads(self, data: bytes) -> bool:
        """Whether stored bytes load as a model (cached: a store file never changes)."""
        import models

        digest = hashlib.sha256(data).hexdigest()
        if digest not in self._valid:
            try:
                models.model_from_bytes(data)
                self._valid[digest] = True
            except Exception as exc:  # a corrupt file may raise anything: it is not served
                log.warning("stored model refused for serving (%d bytes): %s", len(data), exc)
                self._valid[digest] = False
        return self._valid[digest]


def is_name(name: str) -> bool:
    """Whether ``name`` can be one key chunk (a skill or job name)."""
    try:
        check_name("name", name)
        return True
    except ValueError:
        return False
