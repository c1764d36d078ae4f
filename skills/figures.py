"""Pictures of the LASA-on-S^2 study in the manner of the paper's figures 3 to 5.

- ``plot_field``: the learned field on the sphere (surface coloured by speed, arrows for the
  direction), demonstrations (white), reproductions from the demonstrations' starts (blue)
  and from random points around them (black).  Paper figures 3 and 6.
- ``plot_stability``: rollouts from the 1000 uniform starts, green where they converge and red
  where they do not, seen from above the goal and from below.  Paper figure 4.
- ``plot_metrics``: success rate, velocity MSE and DTWD per shape and method, one dot per
  trained model.  Paper figure 5.
- ``write_shape_figures``: the study's ``fig_field_<shape>.png`` and
  ``fig_stability_<shape>.png`` (all methods side by side).

The sphere is drawn in orthographic projection with hidden points masked (what matplotlib's
3-D axes do not do), so far-side curves never show through.  matplotlib is imported lazily,
with the Agg backend unless one is already chosen.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

METHOD_LABELS = {"rsds": "RSDS", "euclidean_flow": "EuclideanFlow",
                 "projected_euclidean_flow": "Projected EuclideanFlow",
                 "geodesic": "Geodesic field (no learning)"}
METHOD_COLORS = {"rsds": "tab:blue", "euclidean_flow": "tab:orange",
                 "projected_euclidean_flow": "tab:red", "geodesic": "tab:gray"}
METHODS = tuple(METHOD_LABELS)  # the order of every table and picture


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


class View:
    """Orthographic view of the unit sphere from direction ``elev``/``azim`` (degrees)."""

    def __init__(self, elev: float = 60.0, azim: float = -90.0):
        el, az = math.radians(elev), math.radians(azim)
        self.n = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        up0 = np.array([0.0, 0.0, 1.0]) if abs(self.n[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
        right = np.cross(up0, self.n)
        self.right = right / np.linalg.norm(right)
        self.up = np.cross(self.n, self.right)

    def project(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) -> 2-D coordinates (..., 2) and visibility (...,) (front hemisphere)."""
        x = np.asarray(x)
        xy = np.stack([x @ self.right, x @ self.up], axis=-1)
        return xy, (x @ self.n) > 0.0

    def front_points(self, n: int) -> np.ndarray:
        """About n points (Fibonacci lattice) on the visible hemisphere, (m, 3)."""
        k = np.arange(2 * n) + 0.5
        phi = np.arccos(1 - 2 * k / (2 * n))
        theta = math.pi * (1 + 5**0.5) * k
        p = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], -1)
        return p[(p @ self.n) > 0.05]

    def grid(self, res: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres of the disk, as sphere points (m, 3), and their mask (res, res)."""
        u = np.linspace(-1, 1, res)
        uu, vv = np.meshgrid(u, u)
        inside = uu**2 + vv**2 < 1.0 + 4.0 / res  # a pixel beyond the rim: clipped when drawn
        w = np.sqrt(np.clip(1 - uu**2 - vv**2, 0, None))
        pts = uu[..., None] * self.right + vv[..., None] * self.up + w[..., None] * self.n
        pts = pts / np.linalg.norm(pts, axis=-1, keepdims=True)
        return pts[inside], inside


def _masked_lines(view: View, paths: np.ndarray) -> np.ndarray:
    """(T, N, 3) paths -> (N, T, 2) projected, with hidden points set to NaN."""
    xy, vis = view.project(np.transpose(paths, (1, 0, 2)))
    xy = xy.copy()
    xy[~vis] = np.nan
    return xy


def _sphere_disk(ax, view: View, image: np.ndarray | None = None, cmap="viridis",
                 vmax: float | None = None):
    """The sphere's disk: a speed image (if given) with Lambert shading, and its rim."""
    if image is not None:
        im = ax.imshow(image, origin="lower", extent=(-1, 1, -1, 1), cmap=cmap, vmin=0,
                       vmax=vmax, interpolation="bilinear", zorder=0)
    else:
        res = 200
        u = np.linspace(-1, 1, res)
        uu, vv = np.meshgrid(u, u)
        shade = np.sqrt(np.clip(1 - uu**2 - vv**2, 0, None))
        shade = np.where(uu**2 + vv**2 < 1, 0.55 + 0.45 * shade, np.nan)
        im = ax.imshow(shade, origin="lower", extent=(-1, 1, -1, 1), cmap="Greys_r", vmin=0,
                       vmax=1.3, zorder=0)
    rim = _plt().Circle((0, 0), 1.0, fill=False, lw=1.0, color="0.3")
    ax.add_patch(rim)
    im.set_clip_path(rim)
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.axis("off")
    return im


def _velocity(model, x: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        out = []
        xt = torch.as_tensor(x, dtype=model.attractor.dtype)
        for chunk in torch.split(xt, 2000):
            out.append(model.velocity(chunk))
        return torch.cat(out).numpy()


def plot_field(ax, model, demos: list[np.ndarray], starts_repro: list[np.ndarray],
               random_repro: list[np.ndarray], *, title: str = "", view: View | None = None,
               image_res: int = 90, n_arrows: int = 350, vmax: float | None = None):
    """The learned field on the sphere; ``demos`` and the reproductions are (T, 3) paths."""
    _plt()  # selects the Agg backend before anything draws
    view = view or View()
    pts, inside = view.grid(image_res)
    speed = np.full(inside.shape, np.nan)
    speed[inside] = np.linalg.norm(_velocity(model, pts), axis=-1)
    if vmax is None:
        vmax = float(np.nanpercentile(speed, 99))
    im = _sphere_disk(ax, view, speed, cmap="viridis", vmax=vmax)
    ap = view.front_points(n_arrows)
    v = _velocity(model, ap)
    xy, _ = view.project(ap)
    dxy = np.stack([v @ view.right, v @ view.up], axis=-1)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    dxy = dxy / np.where(norm > 0, norm, 1.0)  # unit length in space: foreshortened in view
    ax.quiver(xy[:, 0], xy[:, 1], dxy[:, 0], dxy[:, 1], color="0.15", alpha=0.6,
              angles="xy", scale_units="xy", scale=14, width=0.004, zorder=1)
    for paths, color, lw, z in ((demos, "white", 2.2, 2), (random_repro, "black", 1.0, 3),
                                (starts_repro, "tab:blue", 1.4, 4)):
        for p in paths:
            line = _masked_lines(view, np.asarray(p)[:, None, :])[0]
            ax.plot(line[:, 0], line[:, 1], color=color, lw=lw, zorder=z)
    gxy, _ = view.project(np.array([0.0, 0.0, 1.0]))
    ax.plot(*gxy, marker="*", color="gold", ms=11, mec="k", zorder=5)
    if title:
        ax.set_title(title, fontsize=10)
    return im


def plot_stability(axes, paths: np.ndarray, success: np.ndarray, *, title: str = "",
                   max_lines: int = 1000):
    """Rollouts (T, N, 3) coloured by ``success`` (N,) bool, on two axes: seen from above the
    goal (north pole) and from below (south pole)."""
    from matplotlib.collections import LineCollection

    idx = np.arange(paths.shape[1])[:max_lines]
    for ax, view in zip(axes, (View(60.0, -90.0), View(-60.0, 90.0)), strict=True):
        _sphere_disk(ax, view)
        lines = _masked_lines(view, paths[:, idx])
        # failures on top and bolder: a few red curves must not hide under 1000 green ones
        for ok, color, lw, alpha, z in ((True, "tab:green", 0.5, 0.45, 1),
                                        (False, "red", 1.0, 0.95, 2)):
            sel = lines[success[idx] == ok]
            if len(sel):
                ax.add_collection(LineCollection(list(sel), colors=color, linewidths=lw,
                                                 alpha=alpha, zorder=z))
        gxy, gvis = view.project(np.array([0.0, 0.0, 1.0]))
        if gvis:
            ax.plot(*gxy, marker="*", color="gold", ms=10, mec="k", zorder=5)
    if title:
        axes[0].set_title(title, fontsize=10)


def plot_metrics(rows: list[dict], path, unit: str = "rad") -> None:
    """Paper figure 5: success rate, velocity MSE and DTWD per shape and method (dots = seeds);
    ``unit``: the manifold's distance unit ("" where it has none)."""
    plt = _plt()
    shapes = list(dict.fromkeys(r["shape"] for r in rows))
    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    # (column, axis label, factor); the CSV holds the success rate in percent already
    keys = (("success_rate", "success rate (%)", 1.0),
            ("velocity_mse", f"velocity MSE ({unit}²/s²)" if unit else "velocity MSE (1/s²)",
             1.0), ("dtwd", f"DTWD ({unit})" if unit else "DTWD", 1.0))
    width = 0.8 / max(len(methods), 1)
    for ax, (key, label, factor) in zip(axes, keys, strict=True):
        for j, m in enumerate(methods):
            for i, s in enumerate(shapes):
                vals = [float(r[key]) * factor for r in rows
                        if r["shape"] == s and r["method"] == m]
                x = i + (j - (len(methods) - 1) / 2) * width
                ax.scatter(np.full(len(vals), x), vals, s=14, color=METHOD_COLORS[m],
                           label=METHOD_LABELS[m] if i == 0 else None, zorder=2)
                if vals:
                    ax.hlines(np.mean(vals), x - width / 2.5, x + width / 2.5,
                              color=METHOD_COLORS[m], lw=2)
        ax.set_xticks(range(len(shapes)), shapes, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(label)
        if key != "success_rate":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    # above the panels: inside one, the legend hid a low success rate (29%) under it
    fig.legend(*axes[0].get_legend_handles_labels(), fontsize=8, loc="upper center",
               ncol=len(methods), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_shape_figures(out: Path, shape: str, seed: int, skill, figure_data: dict) -> None:
    """The field and stability pictures of one (shape, seed) in ``out`` (seed 0 unsuffixed).

    ``figure_data``: method -> (model, the paths of ``skills.evaluate.evaluate_model``)."""
    plt = _plt()
    methods = [m for m in METHODS if m in figure_data]
    demos = [x.numpy() for x, _ in skill.demos]
    suffix = "" if seed == 0 else f"_s{seed}"
    fig, axes = plt.subplots(1, len(methods), figsize=(4.6 * len(methods), 4.9), squeeze=False)
    for ax, method in zip(axes[0], methods, strict=True):
        model, paths = figure_data[method]
        im = plot_field(ax, model, demos, paths["repro"], paths["random"],
                        title=f"{METHOD_LABELS[method]}: {shape}")
        fig.colorbar(im, ax=ax, shrink=0.7, label="speed (rad/s)")
    fig.tight_layout()
    fig.savefig(out / f"fig_field_{shape}{suffix}.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(2, len(methods), figsize=(4.2 * len(methods), 8.4), squeeze=False)
    for j, method in enumerate(methods):
        stab = figure_data[method][1]["stability"]
        plot_stability(
            axes[:, j], stab["paths"], stab["success"],
            title=f"{METHOD_LABELS[method]}: {100 * stab['success_rate']:.1f}% succeed")
    axes[0, 0].text(-1.25, 0, "seen from the goal", rotation=90, va="center", fontsize=9)
    axes[1, 0].text(-1.25, 0, "from the opposite side", rotation=90, va="center", fontsize=9)
    fig.suptitle(f"{shape}: {stab['paths'].shape[1]} rollouts from uniform starts on S²")
    fig.tight_layout()
    fig.savefig(out / f"fig_stability_{shape}{suffix}.png", dpi=110)
    plt.close(fig)
