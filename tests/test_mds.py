"""MDS of paper eq. 1: objective, gradient, MAPE, and degenerate input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from cosim.partition.mds import (
    MDS,
    classical_mds,
    dims_sweep,
    mape,
    objective,
    pick_dims,
    symmetrize,
)


def _direct_objective(x: np.ndarray, d: np.ndarray, p: float) -> float:
    num = den = 0.0
    for i in range(len(x)):
        for j in range(len(x)):
            num += (d[i, j] ** p - np.linalg.norm(x[i] - x[j]) ** p) ** 2
            den += d[i, j] ** (2 * p)
    return num / den


@pytest.mark.parametrize(("p", "symmetric"), [(1.0, True), (2.0, True), (2.0, False), (3.0, True)])
def test_objective_and_gradient_against_direct_evaluation(p: float, symmetric: bool) -> None:
    # At p = 2 the objective is expanded algebraically (T X only); an asymmetric
    # target checks that the expansion still sums over ordered pairs.
    rng = np.random.default_rng(1)
    n, m = 12, 3
    d = rng.uniform(1, 5, (n, n)) * (1 - np.eye(n))
    if symmetric:
        d = symmetrize(d).astype(np.float64)
    x = rng.normal(size=(n, m))
    value, grad = objective(x, d, p)
    assert value == pytest.approx(_direct_objective(x, d, p), rel=1e-10)
    step = 1e-6
    numeric = np.zeros_like(x)
    for k in range(n):
        for c in range(m):
            plus, minus = x.copy(), x.copy()
            plus[k, c] += step
            minus[k, c] -= step
            numeric[k, c] = (_direct_objective(plus, d, p) - _direct_objective(minus, d, p)) / (
                2 * step
            )
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-9)


def test_mape_by_hand() -> None:
    # Four points on a line at 0, 1, 3, 6; the "true" distances are 10% too long
    # except the pair (0, 3), which is 50% too short.
    x = np.array([[0.0], [1.0], [3.0], [6.0]])
    d = cdist(x, x) * 1.1
    d[0, 3] = d[3, 0] = 12.0  # embedded 6, true 12: error 0.5
    # Ten pairs at |1 - 1/1.1| = 1/11 and two at 0.5, over 12 ordered pairs.
    expected = (10 * (1 / 11) + 2 * 0.5) / 12
    value, pairs = mape(d, x)
    assert pairs == 12
    assert value == pytest.approx(expected)


def test_euclidean_distances_are_recovered() -> None:
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 100, (60, 3))
    d = cdist(points, points)
    start = classical_mds(d, 3)
    assert mape(d, start)[0] < 1e-6
    model = MDS(3).fit(d)
    assert model.stress_ < 1e-10
    assert mape(d, model.embedding_)[0] < 1e-5


def test_fit_improves_on_the_classical_start() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 100, (80, 6))
    d = cdist(points, points, metric="cityblock")  # not Euclidean: MDS must approximate
    model = MDS(4).fit(d)
    start_value = objective(model.start_ / d.max(), d / d.max(), 2.0)[0]
    assert model.stress_ < start_value
    assert mape(d, model.embedding_)[0] < mape(d, model.start_)[0]


def test_sweep_picks_where_mape_stops_improving() -> None:
    rng = np.random.default_rng(4)
    points = rng.uniform(0, 100, (70, 4))
    d = cdist(points, points)
    sweep = dims_sweep(d, [1, 2, 3, 4, 5, 6], sample_links=70)
    assert sweep[0].mape > sweep[3].mape
    assert pick_dims(sweep) == 4


def test_degenerate_input_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="need more points than dims"):
        MDS(5).fit(np.ones((4, 4)) - np.eye(4))
    with pytest.raises(ValueError, match="all points are identical"):
        MDS(2).fit(np.zeros((6, 6)))
    disconnected = np.ones((6, 6)) - np.eye(6)
    disconnected[0, 5] = np.inf
    with pytest.raises(ValueError, match="not strongly connected"):
        MDS(2).fit(disconnected)
    with pytest.raises(ValueError, match="not strongly connected"):
        symmetrize(disconnected)
    with pytest.raises(ValueError, match="square"):
        MDS(2).fit(np.ones((3, 4)))
