"""Pictures of the R-LASA study (S^3 and SPD(2)), one (shape, seed) at a time.

Both manifolds are 3-dimensional, so a path is drawn in its *Log coordinates at the goal*:
Log_goal(x) in an orthonormal basis of the goal's tangent space (S^3: the x, y, z parts of
the quaternion's Log, half the rotation vector; SPD(2) at I: the coefficients of log X in the
Frobenius-orthonormal basis of Sym(2)).  This projection is faithful where it matters here:
the distance of a point to the goal is its distance to the origin, and geodesics through the
goal are straight lines.

- ``fig_paths_<shape>.png``: per method, the demonstrations (black; the held-out one dashed)
  and the reproductions from their starts (the method's colour) in Log coordinates; below,
  the held-out demonstration and each method's reproduction of it as glyphs at eight
  instants: rotated frames (x, y, z axes in red, green, blue) on S^3, the ellipses
  {v : v^T X^-1 v = 1} on SPD(2).
- ``fig_stability_<shape>.png``: per method, the success rate's starts in Log coordinates,
  green where the rollout converged and red where it did not (with the failed rollouts).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .figures import METHOD_COLORS, METHOD_LABELS, METHODS, View, _plt

N_GLYPHS = 8  # instants of the glyph strip
MAX_FAILED_PATHS = 60  # failed rollouts drawn in the stability picture


def log_coordinates(skill, x: np.ndarray) -> np.ndarray:
    """(..., n) points (projected onto the manifold first) -> (..., 3) Log coordinates."""
    m = skill.manifold
    xt = m.projx(torch.as_tensor(np.asarray(x), dtype=skill.goal.dtype))
    goal = skill.goal.expand_as(xt)
    with torch.no_grad():
        lg = m.logmap(goal, xt)
        basis = m.tangent_basis(skill.goal)  # (3, n), orthonormal
    return (lg @ basis.T).numpy()


def _frame(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w); columns are the rotated axes."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _glyph(ax, centre, point: np.ndarray, spd: bool, color: str) -> None:
    from matplotlib.patches import Ellipse

    if spd:
        lam, vec = np.linalg.eigh(0.5 * (point.reshape(2, 2) + point.reshape(2, 2).T))
        lam = np.clip(lam, 1e-9, None)
        angle = np.degrees(np.arctan2(vec[1, 1], vec[0, 1]))
        ax.add_patch(Ellipse(centre, 2 * 0.28 * np.sqrt(lam[1]), 2 * 0.28 * np.sqrt(lam[0]),
                             angle=angle, fill=False, lw=1.4, color=color))
        return
    view = View(25.0, -60.0)
    r = _frame(point)
    for k, c in enumerate(("tab:red", "tab:green", "tab:blue")):
        ax.plot([centre[0], centre[0] + 0.36 * r[:, k] @ view.right],
                [centre[1], centre[1] + 0.36 * r[:, k] @ view.up], color=c, lw=1.6)


def _strip(ax, rows: list[tuple[str, str, np.ndarray]], spd: bool) -> None:
    """Glyphs of each path (label, colour, (T, n)) at N_GLYPHS instants, one row a path."""
    for i, (label, color, path) in enumerate(rows):
        idx = np.linspace(0, len(path) - 1, N_GLYPHS).round().astype(int)
        for j, t in enumerate(idx):
            _glyph(ax, (j, -i), path[t], spd, color)
        ax.text(-0.7, -i, label, ha="right", va="center", fontsize=8, color=color)
    ax.set_xlim(-0.6, N_GLYPHS - 0.4)
    ax.set_ylim(-len(rows) + 0.4, 0.6)
    ax.set_aspect("equal")
    ticks = ["0"] + [f"{k}/{N_GLYPHS - 1}" for k in range(1, N_GLYPHS - 1)] + ["1"]
    ax.set_xticks(range(N_GLYPHS), ticks, fontsize=7)
    ax.set_yticks([])
    ax.set_xlabel("fraction of the held-out demonstration's duration", fontsize=8)
    for side in ("top", "right", "left"):
        ax.spines[side].set_visible(False)


def _log_axes(ax, title: str, unit: str) -> None:
    ax.scatter([0], [0], [0], marker="*", s=120, color="gold", edgecolor="k", zorder=5)
    ax.set_title(title, fontsize=9)
    for setter, name in ((ax.set_xlabel, "1"), (ax.set_ylabel, "2"), (ax.set_zlabel, "3")):
        setter(f"Log {name}{unit}", fontsize=7)
    ax.tick_params(labelsize=6)


def write_rlasa_figures(out: Path, shape: str, seed: int, skill, figure_data: dict) -> None:
    """fig_paths_<shape>.png and fig_stability_<shape>.png in ``out`` (seed 0 unsuffixed).

    ``figure_data``: method -> (model, the paths of ``skills.evaluate.evaluate_model``)."""
    plt = _plt()
    spd = skill.manifold.type_name == "spd"
    unit = "" if spd else " (rad)"
    where = "SPD(2), Log at I" if spd else "S³, Log at the identity rotation"
    methods = [m for m in METHODS if m in figure_data]
    suffix = "" if seed == 0 else f"_s{seed}"
    demos = [x.numpy() for x, _ in skill.demos]
    cols = len(methods)
    fig = plt.figure(figsize=(4.2 * cols, 4.4 + 0.75 * (cols + 1)))
    grid = fig.add_gridspec(2, cols, height_ratios=[4.2, 0.75 * (cols + 1)])
    for j, method in enumerate(methods):
        ax = fig.add_subplot(grid[0, j], projection="3d")
        for k, d in enumerate(demos):
            c = log_coordinates(skill, d)
            ax.plot(*c.T, color="k", lw=1.0, ls="--" if k == len(demos) - 1 else "-")
        for r in figure_data[method][1]["repro"]:
            ax.plot(*log_coordinates(skill, r).T, color=METHOD_COLORS[method], lw=1.5)
        _log_axes(ax, f"{METHOD_LABELS[method]}: {shape}", unit)
    strip = fig.add_subplot(grid[1, :])
    rows = [("held-out demo", "k", demos[-1])]
    rows += [(METHOD_LABELS[m], METHOD_COLORS[m], figure_data[m][1]["repro"][-1])
             for m in methods]
    _strip(strip, rows, spd)
    fig.suptitle(f"{shape} on {where}: demonstrations (black, held-out dashed) and "
                 "reproductions", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))  # the title above the panels' own
    fig.savefig(out / f"fig_paths_{shape}{suffix}.png", dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(4.2 * cols, 4.4))
    for j, method in enumerate(methods):
        stab = figure_data[method][1]["stability"]
        ok = stab["success"]
        ax = fig.add_subplot(1, cols, j + 1, projection="3d")
        starts = log_coordinates(skill, stab["paths"][0])
        ax.scatter(*starts[ok].T, s=5, color="tab:green", alpha=0.5, depthshade=False)
        ax.scatter(*starts[~ok].T, s=12, color="red", depthshade=False)
        for i in np.flatnonzero(~ok)[:MAX_FAILED_PATHS]:
            ax.plot(*log_coordinates(skill, stab["paths"][:, i]).T, color="red", lw=0.6,
                    alpha=0.6)
        _log_axes(ax, f"{METHOD_LABELS[method]}: {100 * stab['success_rate']:.1f}% succeed",
                  unit)
    fig.suptitle(f"{shape}: {len(ok)} success-rate starts on {where} (green: converged, "
                 "red: not, with its rollout)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.92))  # the title above the panels' own
    fig.savefig(out / f"fig_stability_{shape}{suffix}.png", dpi=110)
    plt.close(fig)
