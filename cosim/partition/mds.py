"""Multidimensional scaling of the link graph (paper eq. 1-4).

Distances are shortest paths on the capacity-normalized graph (eq. 5),
symmetrized as (d_ij + d_ji) / 2. The embedding minimizes eq. 1,

    J(X) = sum_ij (d_ij^p - |x_i - x_j|^p)^2 / sum_ij d_ij^(2p),

by L-BFGS with the analytic gradient, from the classical-MDS solution of
eq. 3-4. Eq. 3 is read as the usual double centering of the *squared*
distances, B = -1/2 J D^2 J, whose top eigenvectors (scipy's eigsh, not a
full decomposition) give X = U sqrt(Lambda).

For p = 2, |x_i - x_j|^2 = r_i + r_j - 2 x_i.x_j with r_i = |x_i|^2, so the
objective expands into terms that need the n x n target only through T X
(`_QuadraticStress`): one matrix product per evaluation, and no n x n
temporaries. Other p build the residual matrix.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize
from scipy.sparse.linalg import LinearOperator, eigsh

Matrix = NDArray[np.floating]


def symmetrize(distances: Matrix) -> NDArray[np.float32]:
    """(D + D^T) / 2 in float32; a ValueError if some pair is unreachable."""
    d = np.asarray(distances, dtype=np.float32)
    if d.ndim != 2 or d.shape[0] != d.shape[1]:
        raise ValueError(f"distance matrix must be square, got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError(
            "distance matrix has unreachable pairs: the network is not strongly connected"
        )
    out = d + d.T
    out *= 0.5
    return out


def classical_mds(distances: Matrix, n_components: int) -> NDArray[np.float64]:
    """Classical MDS start (eq. 3-4): top eigenvectors of -1/2 J D^2 J via eigsh."""
    return _classical_from_squared(np.square(np.asarray(distances, dtype=np.float64)), n_components)


def _classical_from_squared(d2: NDArray[np.float64], n_components: int) -> NDArray[np.float64]:
    """Classical MDS from the squared distances (the fit shares them with eq. 1 at p = 2)."""
    n = d2.shape[0]
    row_mean = d2.mean(axis=1)
    grand = row_mean.mean()

    def matvec(v: NDArray[np.float64]) -> NDArray[np.float64]:
        v = np.ravel(v)
        # B v with B = -1/2 (D2 - r 1' - 1 r' + g 1 1'), never forming B.
        return -0.5 * (d2 @ v - row_mean * v.sum() - np.full(n, row_mean @ v) + grand * v.sum())

    operator = LinearOperator((n, n), matvec=matvec, dtype=np.float64)
    k = min(n_components, n - 1)
    values, vectors = eigsh(operator, k=k, which="LA", v0=np.ones(n) / np.sqrt(n))
    order = np.argsort(values)[::-1]
    values, vectors = np.clip(values[order], 0.0, None), vectors[:, order]
    x = vectors * np.sqrt(values)
    if k < n_components:
        x = np.hstack([x, np.zeros((n, n_components - k))])
    return x


def objective(
    x: NDArray[np.float64], distances: Matrix, p: float
) -> tuple[float, NDArray[np.float64]]:
    """Eq. 1 and its gradient with respect to X, summed over all ordered pairs."""
    d = np.asarray(distances)
    if p == 2:
        target = np.square(d, dtype=np.float64)
        return _QuadraticStress(target)(np.asarray(x, dtype=np.float64))
    target = d**p if p != 1 else d
    return _objective(x, target, float(np.sum(np.square(target, dtype=np.float64))), p)


class _QuadraticStress:
    """Eq. 1 at p = 2 and its gradient, from one n x n by n x m product per call.

    With E_ij = r_i + r_j - 2 x_i.x_j, the numerator sum (T - E)^2 is
    |T|^2 - 2 <T, E> + |E|^2. Over a symmetric T, <T, E> = 2 r.t - 2 <X, T X>
    (t the row sums of T), and |E|^2 and E X reduce to m x m sums, so only
    T X touches the n x n target (at n = 4,000 on one BLAS thread, 0.063 s
    against 0.223 s for building the residual matrix; docs/partition.md). All
    in float64: the three terms are each about |T|^2 and the objective is a
    few thousandths of it, so float32 would leave the line search a noisy value.
    """

    def __init__(self, target: NDArray[np.float64]) -> None:
        sq_sum = float(np.einsum("ij,ij->", target, target))  # the denominator, as given
        if not np.array_equal(target, target.T):
            # sum (T - E)^2 = |T|^2 - 2 <T, E> + |E|^2 holds for any T, and <T, E> only
            # sees T's symmetric part (E is symmetric); T X needs it symmetric.
            target = 0.5 * (target + target.T)
        self.target = target
        self.row_sums = target.sum(axis=1)
        self.sq_sum = sq_sum

    def __call__(self, x: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        n = x.shape[0]
        tx = self.target @ x  # the only O(n^2 m) step
        r = np.einsum("ij,ij->i", x, x)
        total_r = float(r.sum())
        s = x.sum(axis=0)
        gram = x.T @ x
        xs = x @ s
        t = self.row_sums
        cross = 2.0 * float(r @ t) - 2.0 * float(np.einsum("ij,ij->", x, tx))  # <T, E>
        # |E|^2 = 2n sum r^2 + 2 (sum r)^2 - 8 r.(X s) + 4 |X'X|^2
        e_sq = 2.0 * n * float(r @ r) + 2.0 * total_r**2 - 8.0 * float(r @ xs)
        e_sq += 4.0 * float(np.einsum("ij,ij->", gram, gram))
        value = (self.sq_sum - 2.0 * cross + e_sq) / self.sq_sum
        e_rows = n * r + total_r - 2.0 * xs  # E 1
        ex = np.outer(r, s) + (x.T @ r)[None, :] - 2.0 * (x @ gram)  # E X
        # dJ/dX = -8 (diag(W 1) X - W X) / |T|^2 with W = T - E
        grad = (e_rows - t)[:, None] * x
        grad += tx
        grad -= ex
        grad *= 8.0 / self.sq_sum
        return value, grad


def _objective(
    x: NDArray[np.float64], target: Matrix, denom: float, p: float
) -> tuple[float, NDArray[np.float64]]:
    """Eq. 1 given the fixed d^p matrix and its squared sum (computed once per fit)."""
    xf = x.astype(target.dtype, copy=False)
    sq = np.einsum("ij,ij->i", xf, xf)
    # |x_i - x_j|^2 = r_i + r_j - 2 x_i.x_j, built in place to spare n x n temporaries
    e = xf @ xf.T
    e *= -2.0
    e += sq[:, None]
    e += sq[None, :]
    np.maximum(e, 0.0, out=e)
    if p == 2:
        weight = np.subtract(target, e, out=e)  # the residual is the gradient's weight
        value = float(np.einsum("ij,ij->i", weight, weight).sum(dtype=np.float64)) / denom
    else:
        delta = np.sqrt(e, out=e)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(delta > 0, delta ** (p - 2), 0.0).astype(target.dtype)
        resid = target - delta**p
        value = float(np.einsum("ij,ij->i", resid, resid).sum(dtype=np.float64)) / denom
        weight = resid * scale
    # dJ/dx_k = -4 p sum_j W_kj (x_k - x_j) / S, W symmetric.
    grad = -4.0 * p * (weight.sum(axis=1)[:, None] * xf - weight @ xf) / denom
    return value, grad.astype(np.float64)


def mape(
    distances: Matrix,
    embedding: Matrix,
    *,
    max_pairs: int = 1_000_000,
    random_state: int | None = 0,
) -> tuple[float, int]:
    """Mean absolute percentage error of embedded distances over i != j pairs.

    Exact over all pairs when there are at most `max_pairs`, else over that
    many random pairs. Returns (MAPE as a fraction, number of pairs used).
    """
    d = np.asarray(distances)
    x = np.asarray(embedding, dtype=np.float64)
    n = d.shape[0]
    if n * (n - 1) <= max_pairs:
        i, j = np.nonzero(~np.eye(n, dtype=bool))
    else:
        rng = np.random.default_rng(random_state)
        i = rng.integers(0, n, max_pairs)
        j = rng.integers(0, n - 1, max_pairs)
        j = j + (j >= i)  # uniform over j != i
    true = d[i, j].astype(np.float64)
    if np.any(true <= 0):
        raise ValueError("distance matrix has zero distances between distinct points")
    approx = np.linalg.norm(x[i] - x[j], axis=1)
    return float(np.mean(np.abs(approx - true) / true)), int(i.size)


class MDS:
    """Metric MDS minimizing eq. 1 (scikit-learn conventions).

    Parameters
    ----------
    n_components : dimension m of the projection space.
    p : the power of eq. 1 (the paper uses 2).
    max_iter, tol : L-BFGS limits (iterations, relative objective change).
    """

    def __init__(
        self, n_components: int = 18, *, p: float = 2.0, max_iter: int = 300, tol: float = 1e-7
    ) -> None:
        self.n_components = n_components
        self.p = p
        self.max_iter = max_iter
        self.tol = tol

    def fit(self, distances: Matrix) -> MDS:
        """Embed the symmetric distance matrix `distances` (n x n)."""
        d = np.asarray(distances, dtype=np.float32)
        n = d.shape[0] if d.ndim == 2 else 0
        if d.ndim != 2 or d.shape[1] != n:
            raise ValueError(f"distance matrix must be square, got shape {d.shape}")
        if n <= self.n_components:
            raise ValueError(
                f"{n} points cannot be embedded in {self.n_components} dimensions: "
                "need more points than dims"
            )
        if not np.all(np.isfinite(d)):
            raise ValueError(
                "distance matrix has unreachable pairs: the network is not strongly connected"
            )
        off = d[~np.eye(n, dtype=bool)]
        off_max = off.max()
        if off_max <= 0:
            raise ValueError("all points are identical: every distance is zero")
        if self.p < 1:
            raise ValueError("p must be >= 1")
        del off
        scale = float(off_max)
        # conditioning: the optimizer works on distances in [0, 1]
        squared = np.square(d, dtype=np.float64)
        squared *= 1.0 / scale**2
        start = _classical_from_squared(squared, self.n_components)
        shape = start.shape
        history: list[float] = []
        evaluate: Callable[[NDArray[np.float64]], tuple[float, NDArray[np.float64]]]
        if self.p == 2:
            evaluate = _QuadraticStress(squared)
        else:
            del squared
            unit = d / scale
            target = unit**self.p if self.p != 1 else unit
            denom = float(np.sum(np.square(target, dtype=np.float64)))

            def evaluate(x: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
                return _objective(x, target, denom, self.p)

        def fun(flat: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            value, grad = evaluate(flat.reshape(shape))
            history.append(value)
            return value, grad.ravel()

        result = minimize(
            fun, start.ravel(), jac=True, method="L-BFGS-B",
            options={"maxiter": self.max_iter, "ftol": self.tol, "gtol": 1e-10},
        )  # fmt: skip
        self.embedding_ = result.x.reshape(shape) * scale
        self.start_ = start * scale
        self.stress_ = float(result.fun)
        self.n_iter_ = int(result.nit)
        self.n_evaluations_ = len(history)
        return self

    def fit_transform(self, distances: Matrix) -> NDArray[np.float64]:
        return self.fit(distances).embedding_


@dataclass(frozen=True)
class SweepPoint:
    dims: int
    mape: float
    stress: float


def dims_sweep(
    distances: Matrix,
    dims: list[int],
    *,
    p: float = 2.0,
    sample_links: int = 1500,
    random_state: int = 0,
) -> list[SweepPoint]:
    """MAPE against the projection dimension (paper Fig. 2-3), on a random subset of links."""
    d = np.asarray(distances, dtype=np.float32)
    rng = np.random.default_rng(random_state)
    keep = np.sort(rng.choice(d.shape[0], size=min(sample_links, d.shape[0]), replace=False))
    sub = d[np.ix_(keep, keep)]
    points = []
    for m in dims:
        model = MDS(m, p=p).fit(sub)
        points.append(SweepPoint(m, mape(sub, model.embedding_)[0], model.stress_))
    return points


def pick_dims(points: list[SweepPoint], *, tolerance: float = 0.005) -> int:
    """The smallest dimension whose MAPE is within `tolerance` of the sweep's best."""
    best = min(pt.mape for pt in points)
    return min(pt.dims for pt in points if pt.mape <= best + tolerance)
