"""What the panels show, computed from the client's replies and feeds (no widgets here)."""

from __future__ import annotations

import numpy as np

from sim.goal_frame import GoalFrame

FIELD_SPACING = 0.05  # m between two arrows of the field slice
FIELD_HALF_WIDTH = 2  # arrows each side of the tool: a 5 x 5 slice
SERVICES = ("skill_server", "sim", "trainer")
# (label, metadata keys in order of preference) of the training figures a model file carries
TRAINING_FIGURES = (("success", ("success_rate_200", "success_rate")), ("epochs", ("epochs",)),
                    ("loss", ("final_loss",)), ("demos", ("n_demos",)))


def field_slice(tool_pose: np.ndarray, goal: np.ndarray, attractor: np.ndarray):
    """Positions (N, 3) m of a horizontal slice around the tool, and the states (N, 7) to ask
    the skill there: each position at the tool's orientation, moved into the skill's frame by
    the goal shift the simulator applies (sim/goal_frame.py `GoalFrame`), so the arrows are
    the velocities the robot would be commanded there. The linear part of an answer is the
    world-frame velocity (the shift only translates positions)."""
    steps = np.arange(-FIELD_HALF_WIDTH, FIELD_HALF_WIDTH + 1) * FIELD_SPACING
    dx, dy = np.meshgrid(steps, steps)
    offsets = np.stack([dx.ravel(), dy.ravel(), np.zeros(dx.size)], axis=1)
    positions = tool_pose[:3] + offsets
    frame = GoalFrame(np.asarray(attractor, dtype=float), np.asarray(goal, dtype=float))
    at_tool = frame.query(tool_pose[:3], tool_pose[3:]).state
    states = np.repeat(at_tool[None, :], len(positions), axis=0)
    states[:, :3] += offsets
    return positions, states


def liveness_line(views) -> str:
    """``sim up | skill_server up | trainer GONE``: the known services, alive or gone."""
    alive = {v.service for v in views if v.alive}
    known = list(SERVICES) + sorted({v.service for v in views} - set(SERVICES))
    return " | ".join(f"{name} {'up' if name in alive else 'GONE'}" for name in known)


def skill_rows(skills: dict, infos: dict) -> list[tuple]:
    """(name, version, manifold, training figures) of each hosted skill."""
    rows = []
    for name in sorted(skills):
        s = skills[name]
        info = infos.get((name, s.model_version))
        meta = dict(info.metadata) if info is not None else {}
        trained = []
        for label, keys in TRAINING_FIGURES:
            value = next((meta[k] for k in keys if isinstance(meta.get(k), (int, float))), None)
            if value is not None:
                trained.append(f"{label} {value:.3g}")
        rows.append((name, f"v{s.model_version}", s.manifold,
                     ", ".join(trained) or ("built in" if meta.get("description") else "-")))
    return rows


def jobs_rows(frame: dict | None) -> list[tuple]:
    """(job, skill, progress) of the trainer's running and queued jobs."""
    if frame is None:
        return [("(no trainer)", "", "")]
    rows = [(j["job"], j["skill"], f"epoch {j['epoch']}/{j['epochs']}"
             + (f", loss {j['loss']:.3g}" if j.get("loss") is not None else "")
             + (f", {j['eta_s']:.0f} s left" if j.get("eta_s") is not None else ""))
            for j in frame.get("running", [])]
    rows += [(j["job"], j["skill"], "queued") for j in frame.get("queued", [])]
    return rows
