"""Shared pieces of the trainer tests: model files, demonstrations, stack start-up."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from clients import ServiceUnavailable, SkillClient

STARTUP_TIMEOUT = 60.0  # s: services import torch on a shared 2-core machine
POSE_GOAL = np.array([0.5, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0])  # the built-in geodesic skill's attractor
NORTH = np.array([0.0, 0.0, 1.0])


def geodesic_bytes(skill: str, version: int, *, speed: float = 1.0, manifold: str = "pose",
                   attractor=None) -> bytes:
    """An .rsds file of the geodesic field (no flow: fast to evaluate) with a given speed."""
    import torch

    import models
    from models.manifolds import Sphere, pose_manifold

    m = pose_manifold() if manifold == "pose" else Sphere(2)
    goal = POSE_GOAL if manifold == "pose" else NORTH
    model = models.RSDS.geodesic(m, torch.as_tensor(goal if attractor is None else attractor),
                                 speed=speed)
    model.metadata.update({"skill": skill, "version": version})
    return models.model_to_bytes(model)


def lasa_demos(shape: str = "Angle", subsample: int = 50):
    from skills.lasa import load_shape

    skill = load_shape(shape, subsample=subsample)
    return [(x.numpy(), v.numpy()) for x, v in skill.demos]


def client_for(env: dict, timeout: float = 5.0) -> SkillClient:
    return SkillClient(config=env["RSDS_ZENOH_CONFIG"], prefix=env["RSDS_PREFIX"], timeout=timeout)


def wait_served(client: SkillClient, skill: str, version: int, timeout: float = 30.0):
    """Block until a skill server answers ``skill`` at ``version`` (or newer); return the
    version."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            served = {s.name: s.model_version for s in client.skills()}
        except ServiceUnavailable:
            served = {}
        if served.get(skill, 0) >= version:
            return served[skill]
        assert time.monotonic() < deadline, \
            f"{skill} v{version} not served within {timeout} s (serving {served})"
        time.sleep(0.1)


def wait_log(path: Path, words: str, timeout: float = 20.0, start: int = 0) -> str:
    """Block until the log at ``path`` holds ``words`` after byte ``start``; return the line."""
    deadline = time.monotonic() + timeout
    while True:
        text = path.read_bytes()[start:].decode("utf-8", "replace")
        for line in text.splitlines():
            if words in line:
                return line
        assert time.monotonic() < deadline, \
            f"{words!r} not in {path.name} within {timeout} s:\n{text[-2000:]}"
        time.sleep(0.1)
