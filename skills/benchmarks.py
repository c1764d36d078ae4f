"""The data sets the study runs on, by name: LASA on S^2, R-LASA on S^3 and on SPD(2).

A ``Benchmark`` is what differs between them; everything else (training, metrics, the report)
is ``skills.study``'s, the same for all:

- ``shapes``, ``load``: the shape names and one shape as a ``DemoSet`` (subsampled, one
  demonstration held out);
- ``start_radius``: where the success rate's 1000 starts are drawn.  Spheres are compact and
  draw them uniformly (the radius is ignored); SPD is not, so the starts are uniform in the
  geodesic ball of ``SPD_START_FACTOR`` times the shape's largest distance from the goal
  (docs/metrics.md);
- ``write_figures``: the pictures of one (shape, seed);
- ``title``, ``distance``: results.md's heading and the unit of the manifold's distance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from . import lasa, rlasa
from .figures import write_shape_figures
from .figures_rlasa import write_rlasa_figures

SPD_START_FACTOR = 1.5  # success starts on SPD: geodesic radius up to 1.5 x the data's largest


@dataclass(frozen=True)
class Benchmark:
    name: str
    title: str
    distance: str  # unit of the manifold's distance: "rad", or "" (SPD's is dimensionless)
    shapes: Callable[[], tuple[str, ...]]
    load: Callable[..., object]  # (shape, *, subsample, radius) -> DemoSet
    start_radius: Callable[[object], float]  # DemoSet -> geodesic radius of the success starts
    write_figures: Callable[..., None]  # (out, shape, seed, skill, figure_data)


def _load_lasa(shape, *, subsample, radius):
    return lasa.load_shape(shape, radius=radius, subsample=subsample)


def _rlasa_loader(manifold: str):
    def load(shape, *, subsample, radius):  # radius: LASA's scale, not R-LASA's (given data)
        # unit_goal: 100 I -> I, an isometry (see skills/rlasa.py); a no-op on S^3
        return rlasa.load_rlasa(shape, manifold, subsample=subsample, unit_goal=True)

    return load


def _unused_radius(skill) -> float:
    return 1.0  # spheres draw uniform starts whatever the radius


BENCHMARKS = {
    "lasa": Benchmark("lasa", "LASA on S²: RSDS vs EuclideanFlow", "rad", lasa.available_shapes,
                      _load_lasa, _unused_radius, write_shape_figures),
    "rlasa-uq": Benchmark("rlasa-uq", "R-LASA on S³ (unit quaternions): RSDS vs EuclideanFlow",
                          "rad", lambda: rlasa.available_shapes("uq"), _rlasa_loader("uq"),
                          _unused_radius, write_rlasa_figures),
    "rlasa-spd": Benchmark("rlasa-spd", "R-LASA on SPD(2) (affine-invariant metric): RSDS vs "
                           "EuclideanFlow", "", lambda: rlasa.available_shapes("spd"),
                           _rlasa_loader("spd"), lambda s: SPD_START_FACTOR * s.radius,
                           write_rlasa_figures),
}


def benchmark(name: str) -> Benchmark:
    """The benchmark called ``name``; ValueError listing the valid names."""
    if name not in BENCHMARKS:
        raise ValueError(f"unknown benchmark {name!r}; valid benchmarks: {', '.join(BENCHMARKS)}")
    return BENCHMARKS[name]
