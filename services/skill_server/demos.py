"""The demonstrations of a hosted skill, where the server knows them: ``<prefix>/skill/<s>/demos``.

A skill's demonstrations are known when its model file ``<stem>.rsds`` has a demonstration file
``<stem>_demos.npz`` beside it (services/trainer/demofile.py's format; the layout of
skills/shipped/, which apps/make_shipped writes). A model that came over Zenoh (published or
fetched from a trainer's store) has none here: the reply is ``not_found`` and the info reply
says ``demos: 0``. What travels is for drawing, not for training: the positions of at most
MAX_DEMOS demonstrations, each thinned to at most MAX_POINTS states (ends kept), in the skill's
own frame (toward its attractor).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np

from protocol import ErrorCode, ProtocolError, encode_array
from services.trainer.demofile import DemoFileError, load_demos

log = logging.getLogger("rsds.skill_server")

MAX_DEMOS = 64  # demonstrations in one reply
MAX_POINTS = 200  # states of each (64 x 200 x 7 float64 is 717 kB: well under the link cap)
SUFFIX = "_demos.npz"


def beside(source: str) -> Path | None:
    """The demonstration file of a model loaded from the file ``source``, if there is one."""
    path = Path(source)
    if path.suffix != ".rsds":  # not a file (a key of a publication or a store, "built in")
        return None
    demos = path.with_name(path.stem + SUFFIX)
    return demos if demos.is_file() else None


def thin(positions: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """At most ``max_points`` states of ``positions`` (T, n), evenly spread, first and last
    kept."""
    if len(positions) <= max_points:
        return positions
    return positions[np.unique(np.linspace(0, len(positions) - 1, max_points).round().astype(int))]


class Demonstrations:
    """The demonstrations of each hosted (skill, version), read once from beside its file."""

    def __init__(self):
        self._lock = threading.Lock()
        self._known: dict[tuple[str, int], list[np.ndarray]] = {}

    def of(self, skill) -> list[np.ndarray]:
        """The thinned positions of a `HostedSkill`'s demonstrations ([] when unknown)."""
        key = (skill.name, skill.version)
        with self._lock:
            if key in self._known:
                return self._known[key]
        demos = self._read(skill)
        with self._lock:
            if len(self._known) > 256:  # versions swapped out long ago
                self._known.clear()
            self._known[key] = demos
        return demos

    def _read(self, skill) -> list[np.ndarray]:
        path = beside(skill.source)
        if path is None:
            return []
        try:
            _, pairs = load_demos(path)
        except DemoFileError as exc:  # a bad file beside a good model: the model still serves
            log.warning("demonstrations of %s v%d not served: %s", skill.name, skill.version, exc)
            return []
        demos = [thin(x) for x, _ in pairs[:MAX_DEMOS] if x.ndim == 2
                 and x.shape[1] == skill.ambient_dim and np.all(np.isfinite(x))]
        log.info("%s v%d: %d demonstration(s) from %s", skill.name, skill.version, len(demos),
                 path)
        return demos

    def reply(self, skill) -> dict:
        """The ``demos`` reply of a hosted skill, or ``not_found`` when none are known."""
        demos = self.of(skill)
        if not demos:
            raise ProtocolError(ErrorCode.NOT_FOUND, f"the demonstrations of {skill.name!r} "
                                f"v{skill.version} are not known to this server (source "
                                f"{skill.source})")
        return {"skill": skill.name, "model_version": skill.version,
                "demos": [encode_array(np.ascontiguousarray(x)) for x in demos]}
