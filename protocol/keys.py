"""Zenoh key expressions, in one place: every key of every process is built here
(docs/protocol.md lists them).

All keys live under one prefix (default ``rsds``), so several robots or labs can share one Zenoh
network by choosing different prefixes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_PREFIX = "rsds"

# A name that is safe as one key-expression chunk: no '/', no wildcards, no '$'.
# The keys under rsds/robot/<id>/ and rsds/robot/<id>/goal/<gid>/ (docs/protocol.md).
ROBOT_LEAVES = ("state", "execute", "perturb", "reset", "camera", "teach", "guide")
GOAL_LEAVES = ("feedback", "result", "shift", "cancel")
TEACH_LEAVES = ("stop", "cancel", "result")  # rsds/robot/<id>/teach/<tid>/<leaf>


def _leaf(leaf: str, known: tuple[str, ...]) -> str:
    if leaf not in known:
        raise ValueError(f"unknown key {leaf!r}; expected one of {list(known)}")
    return leaf


_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$")


def check_name(kind: str, name: str) -> str:
    """Return ``name`` if it can be one key chunk, else raise ValueError saying why."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"invalid {kind} name {name!r}: use 1-64 characters of letters, digits, '_', '-', '.'"
            " (not starting with '-' or '.')"
        )
    return name


@dataclass(frozen=True)
class Keys:
    """Key expressions under one prefix."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self):
        if not self.prefix or any(c in self.prefix for c in "*$#?") or self.prefix.endswith("/"):
            raise ValueError(f"invalid key prefix {self.prefix!r}")

    # skill server
    def skills(self) -> str:
        return f"{self.prefix}/skills"

    def velocity(self, skill: str) -> str:
        return f"{self.prefix}/skill/{check_name('skill', skill)}/velocity"

    def info(self, skill: str) -> str:
        return f"{self.prefix}/skill/{check_name('skill', skill)}/info"

    def demos(self, skill: str) -> str:
        return f"{self.prefix}/skill/{check_name('skill', skill)}/demos"

    def demos_any(self) -> str:
        return f"{self.prefix}/skill/*/demos"

    def velocity_any(self) -> str:
        return f"{self.prefix}/skill/*/velocity"

    def info_any(self) -> str:
        return f"{self.prefix}/skill/*/info"

    # model publication
    def model(self, skill: str) -> str:
        return f"{self.prefix}/model/{check_name('skill', skill)}"

    def model_any(self) -> str:
        return f"{self.prefix}/model/*"

    def model_fetch(self, skill: str) -> str:
        """Queryable of a model store: answers with the newest ``.rsds`` file of a skill."""
        return f"{self.prefix}/store/{check_name('skill', skill)}"

    def model_fetch_any(self) -> str:
        return f"{self.prefix}/store/*"

    # trainer
    def train(self) -> str:
        return f"{self.prefix}/train"

    def train_progress(self, job: str) -> str:
        return f"{self.prefix}/train/{check_name('job', job)}/progress"

    def train_any_progress(self) -> str:
        return f"{self.prefix}/train/*/progress"

    def train_cancel(self, job: str) -> str:
        return f"{self.prefix}/train/{check_name('job', job)}/cancel"

    def train_any_cancel(self) -> str:
        return f"{self.prefix}/train/*/cancel"

    # robot (simulator service)
    def robot(self, robot: str, leaf: str) -> str:
        return f"{self.prefix}/robot/{check_name('robot', robot)}/{_leaf(leaf, ROBOT_LEAVES)}"

    def goal(self, robot: str, goal_id: str, leaf: str) -> str:
        return (
            f"{self.prefix}/robot/{check_name('robot', robot)}/goal/"
            f"{check_name('goal', goal_id)}/{_leaf(leaf, GOAL_LEAVES)}"
        )

    def goal_any(self, robot: str, leaf: str) -> str:
        return (f"{self.prefix}/robot/{check_name('robot', robot)}/goal/*/"
                f"{_leaf(leaf, GOAL_LEAVES)}")

    # telemetry (protocol/telemetry.py): one frame a second from each service instance
    def telemetry(self, service: str, instance: str) -> str:
        service, instance = check_name("service", service), check_name("instance", instance)
        return f"{self.prefix}/telemetry/{service}/{instance}"

    def telemetry_any(self) -> str:
        return f"{self.prefix}/telemetry/*/*"

    def teach(self, robot: str, teach_id: str, leaf: str) -> str:
        return (f"{self.prefix}/robot/{check_name('robot', robot)}/teach/"
                f"{check_name('teach', teach_id)}/{_leaf(leaf, TEACH_LEAVES)}")

    def teach_any(self, robot: str, leaf: str) -> str:
        return (f"{self.prefix}/robot/{check_name('robot', robot)}/teach/*/"
                f"{_leaf(leaf, TEACH_LEAVES)}")

    # liveliness
    def alive(self, service: str, instance: str) -> str:
        service, instance = check_name("service", service), check_name("instance", instance)
        return f"{self.prefix}/alive/{service}/{instance}"

    def alive_any(self, service: str | None = None) -> str:
        if service is None:
            return f"{self.prefix}/alive/**"
        return f"{self.prefix}/alive/{check_name('service', service)}/*"

    def name_at(self, key: str, index: int) -> str:
        """The chunk at ``index`` after the prefix (the skill of ``rsds/skill/<s>/velocity``
        at 1)."""
        rest = str(key)[len(self.prefix) + 1 :]
        return rest.split("/")[index]
