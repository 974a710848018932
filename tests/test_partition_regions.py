"""Which DPGMM components become regions: the size cut and the broad (background) rule."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from cosim.partition.pipeline import broad_components, region_components


def _places_and_background(*, n_background: int) -> tuple[np.ndarray, np.ndarray]:
    """Four tight groups of 100 points at the corners of a square in 3-D, labels 0-3,
    then `n_background` points spread uniformly over a box around them all, label 4."""
    rng = np.random.default_rng(7)
    corners = np.array([[-3, -3, 0], [-3, 3, 0], [3, -3, 0], [3, 3, 0]], np.float64)
    groups = [c + 0.3 * rng.standard_normal((100, 3)) for c in corners]
    spread = rng.uniform(-6.0, 6.0, size=(n_background, 3))
    points = np.vstack([*groups, spread])
    labels = np.repeat(np.arange(5), [100, 100, 100, 100, n_background])
    return points, labels


def test_a_component_wider_than_all_the_points_is_broad_and_the_places_are_not() -> None:
    points, labels = _places_and_background(n_background=150)
    assert broad_components(points, labels, 5).tolist() == [False] * 4 + [True]
    # Without the spread points no group is as wide as the four together.
    places = labels < 4
    assert not broad_components(points[places], labels[places], 4).any()
    # A component of d points or fewer has a singular covariance and is not broad,
    # however far apart they lie.
    few = labels.copy()
    few[400:403] = 5
    assert broad_components(points, few, 6)[4:].tolist() == [True, False]


def _model(labels: np.ndarray, n: int) -> SimpleNamespace:
    return SimpleNamespace(labels_=labels, n_clusters_=n,
                           counts_=np.bincount(labels, minlength=n))  # fmt: skip


def test_the_broad_component_makes_no_region_unless_kept_or_alone() -> None:
    points, labels = _places_and_background(n_background=150)
    model = _model(labels, 5)
    drop = SimpleNamespace(min_region_points=20, background="drop")
    keep = SimpleNamespace(min_region_points=20, background="keep")
    assert region_components(model, points, drop).tolist() == [True] * 4 + [False]
    assert region_components(model, points, keep).all()
    # The size cut still applies: with groups under it, the broad component is all there
    # is, and a partition needs a region.
    small = SimpleNamespace(min_region_points=101, background="drop")
    assert region_components(model, points, small).tolist() == [False] * 4 + [True]
