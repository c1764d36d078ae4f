"""``fig_panels.png``: one small panel per shape, so that a bad fit is seen at a glance.

Each panel shows a shape's demonstrations (grey; the held-out one black), the learned
model's reproductions from their starts (blue; from the held-out start bold) and the geodesic
field's paths from the same starts (orange, dashed: what no learning gives), with the ratio of
the two DTWDs to the held-out demonstration (the study's "DTWD / geodesic field's") in the
title, red where it misses ``report.FIDELITY_TARGET``.

The paths are drawn in Log coordinates at the goal, the two ambient coordinates of
Log_goal(x) that vary most over the demonstrations: on LASA's S² (goal at the north pole)
that is the letter as written, x and y.  The reproductions are recomputed from the study's
saved models (``models/<shape>_<method>_s<seed>.rsds``): a few rollouts a shape, and
``--summarize`` draws the page again without training.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

import models

from . import metrics
from .evaluate import GEODESIC, REPRO_DT, geodesic_reference
from .figures import METHOD_COLORS, METHOD_LABELS, _plt
from .report import FIDELITY_TARGET

COLUMNS = 6  # panels a row


def reproductions(model, skill) -> list[np.ndarray]:
    """The model's Exp-Euler paths from every demonstration's start (the held-out one last),
    each as long as its demonstration (the study's reproductions)."""
    starts = torch.stack([x[0] for x, _ in skill.demos])
    steps = [int(math.ceil(float(t[-1] - t[0]) / REPRO_DT)) for t in skill.times]
    return [p.numpy() for p in metrics.reproduce(model, starts, REPRO_DT, steps)]


def _plane(skill):
    """x -> (T, 2): the two ambient coordinates of Log_goal(x) that vary most on the demos."""
    m, g = skill.manifold, skill.goal

    def log(x):
        x = torch.as_tensor(x, dtype=g.dtype)
        return m.logmap(g.expand_as(x), x).numpy()

    spread = np.concatenate([log(x) for x, _ in skill.demos]).std(axis=0)
    axes = np.sort(np.argsort(spread)[-2:])
    return lambda x: log(x)[:, axes]


def _ratio(rows: list[dict], shape: str, method: str) -> float:
    def mean(m):
        vals = [float(r["dtwd"]) for r in rows if r["shape"] == shape and r["method"] == m]
        return sum(vals) / len(vals) if vals else float("nan")
    return mean(method) / mean(GEODESIC)


def _panel(ax, skill, learned, geodesic, ratio: float, method: str) -> None:
    plane = _plane(skill)
    for i, (x, _) in enumerate(skill.demos):
        held_out = i == len(skill.demos) - 1
        p = plane(x.numpy())
        ax.plot(p[:, 0], p[:, 1], color="k" if held_out else "0.6", lw=1.6 if held_out else 0.9)
    # orange, not the geodesic's table grey: the demonstrations are grey here
    for paths, color, style in ((geodesic, "tab:orange", "--"),
                                (learned, METHOD_COLORS[method], "-")):
        for i, path in enumerate(paths or []):
            p = plane(path)
            bold = i == len(paths) - 1
            ax.plot(p[:, 0], p[:, 1], style, color=color, lw=1.6 if bold else 0.7,
                    alpha=1.0 if bold else 0.6)
    ax.plot(0, 0, marker="*", color="gold", ms=8, mec="k")
    # equal scales by widening the data limits, not by shrinking the box: every panel fills
    # its cell, so a tall shape's title cannot run into the row above
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xticks([])
    ax.set_yticks([])
    ok = ratio <= FIDELITY_TARGET
    text = "no model" if learned is None else f"{ratio:.2f} of geodesic"
    ax.set_title(f"{skill.name}\n{text}", fontsize=7, color="k" if ok else "red")


def write_panels(path: Path, rows: list[dict], load_skill, model_dir: Path, *,
                 method: str = "rsds") -> None:
    """One panel per shape of ``rows`` (their first seed) at ``path``.  ``load_skill(shape)``:
    the shape's DemoSet as the study loaded it; ``model_dir``: the study's saved models."""
    plt = _plt()
    shapes = list(dict.fromkeys(r["shape"] for r in rows))
    seed = min(int(r["seed"]) for r in rows)
    n_cols = min(COLUMNS, len(shapes))  # a short study is not a wide empty page
    n_rows = math.ceil(len(shapes) / n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(max(1.9 * n_cols, 6.4), 1.75 * n_rows + 0.5),
                             squeeze=False)
    for ax in axes.flat[len(shapes):]:
        ax.axis("off")
    for ax, shape in zip(axes.flat, shapes, strict=False):  # spare panels stay blank
        skill = load_skill(shape)
        saved = model_dir / f"{shape}_{method}_s{seed}.rsds"
        learned = reproductions(models.load_model(saved), skill) if saved.exists() else None
        _panel(ax, skill, learned, reproductions(geodesic_reference(skill), skill),
               _ratio(rows, shape, method), method)
    n_seeds = len({r["seed"] for r in rows})
    over = f"mean DTWD over {n_seeds} seeds" if n_seeds > 1 else "DTWD"
    fig.suptitle(f"{METHOD_LABELS[method]} (blue) against the geodesic field (orange, dashed), "
                 f"paths of seed {seed}\ndemonstrations grey, the held-out one black; title: "
                 f"{over} as a fraction of the geodesic field's, red above "
                 f"{FIDELITY_TARGET:g}", fontsize=7)
    # fixed margins: tight_layout with equal-aspect panels left a band above the first row
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.02, top=1 - 0.85 / fig.get_figheight(),
                        wspace=0.08, hspace=0.45)
    fig.savefig(path, dpi=110)
    plt.close(fig)
