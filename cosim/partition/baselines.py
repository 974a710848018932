"""Baseline partitions for the comparison (paper Fig. 5): k-means and EM-GMM."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cosim.partition.evaluate import centre_links

ILL_CONDITIONED = 1e10  # covariance condition number above which a fit is called broken


@dataclass(frozen=True)
class Partition:
    link_region: NDArray[np.int64]
    centres: NDArray[np.int64]
    status: str  # "ok", or why the fit is not usable


def fit_baseline(
    method: str,
    points: NDArray[np.float64],
    link_coords: NDArray[np.float64],
    k: int,
    *,
    random_state: int = 0,
) -> Partition:
    """Fit `method` ("kmeans" or "gmm") with k clusters on `points`; regions for every link."""
    # Imported here: scikit-learn takes most of a second to import, and the
    # co-simulation reads a cached partition through this package without fitting.
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    if method == "kmeans":
        model = KMeans(k, n_init=4, random_state=random_state).fit(points)
        regions = model.predict(link_coords)
        return Partition(regions, centre_links(link_coords, model.cluster_centers_, regions), "ok")
    if method != "gmm":
        raise ValueError(f"unknown baseline {method!r}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", ConvergenceWarning)
            gmm = GaussianMixture(k, covariance_type="full", random_state=random_state).fit(points)
    except (ValueError, np.linalg.LinAlgError, ConvergenceWarning) as exc:
        return Partition(
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            f"failed: {' '.join(str(exc).split())[:120]}",
        )
    condition = max(np.linalg.cond(c) for c in gmm.covariances_)
    status = (
        "ok"
        if condition < ILL_CONDITIONED
        else f"ill-conditioned covariance (condition {condition:.1e})"
    )
    regions = gmm.predict(link_coords)
    return Partition(regions, centre_links(link_coords, gmm.means_, regions), status)
