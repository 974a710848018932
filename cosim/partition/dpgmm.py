"""Dirichlet-process Gaussian mixture by collapsed Gibbs sampling (paper eq. 6-11).

The component parameters are integrated out under a Normal-Wishart base
measure (mean mu0, scale kappa0, degrees of freedom nu0, scale matrix psi0),
so a point's likelihood under a component is the Student-t posterior
predictive of the points already in it, and the Chinese restaurant process
(eq. 11) weighs components by their size and a new one by alpha.

Each component keeps the Cholesky factor of its posterior scale matrix psi_n
and its log-determinant, updated by rank one when a point joins or leaves,
so the predictive costs O(d^2) per component. Single-site Gibbs mixes badly,
so sweeps alternate with split-merge moves (sequentially allocated, Dahl
2005), and the chain starts from a k-means over-clustering. The per-point
loops are compiled with numba.

Data-driven defaults (used where a hyper-parameter is None): mu0 = data mean,
kappa0 = 0.01 (a vague prior on the component mean), nu0 = 2 (d + 2) (a
moderately informative prior on the shape, so that points stacked on one link
do not each get a component of their own), and psi0 chosen so that the prior
mean of a component covariance is the data covariance divided by
`cov_shrink` (default 20: a component is expected to span about a fifth of the
data in each direction; smaller values give fewer, broader regions).

With `group_repeats`, points that repeat (trip ends on one link) move together: the
chain runs over the distinct points, each weighing its repeats in the likelihood and
counting once in the Chinese restaurant process, so that a larger sample of the same
demand does not make each new component dearer.

Optionally the sampler also learns two of them after each sweep:
`sample_alpha` draws the concentration under a Gamma(shape, rate) prior by
Escobar and West's (1995) auxiliary-variable step, and `sample_scale` draws
the prior scale s (psi0 = s (nu0 - d - 1) cov, so s = 1 / cov_shrink) under a
log-uniform prior by random-walk Metropolis on log s, with the labels fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.special import gammaln
from threadpoolctl import threadpool_limits

Array = NDArray[np.float64]
MAX_COMPONENTS = 1024  # slots; a new component is not offered once all are in use


# ------------------------------------------------------------------ kernels
@njit(cache=True)
def _chol_rank1(lower: Array, v: Array, sign: float) -> float:
    """In place: lower <- chol(lower lower^T + sign v v^T); v is overwritten.

    Returns det(new) / det(old), the product of the squared diagonal ratios (it is
    1 + sign v^T (L L^T)^-1 v), or 0 if the downdate would lose definiteness.
    """
    d = v.size
    ratio = 1.0
    for k in range(d):
        lkk = lower[k, k]
        r2 = lkk * lkk + sign * v[k] * v[k]
        if r2 <= 0.0:
            return 0.0
        r = math.sqrt(r2)
        c = r / lkk
        inv_c = lkk / r
        s = v[k] / lkk
        lower[k, k] = r
        ratio *= c * c
        for i in range(k + 1, d):
            lower[i, k] = (lower[i, k] + sign * s * v[i]) * inv_c
            v[i] = c * v[i] - s * lower[i, k]
    return ratio


@njit(cache=True)
def _logdet(lower: Array) -> float:
    total = 0.0
    for k in range(lower.shape[0]):
        total += math.log(lower[k, k])
    return 2.0 * total


# In _add and _remove the log-determinant moves by the log of the rank-one update's
# determinant ratio: one log instead of d, and no temporaries (`work`: scratch of length d).
@njit(cache=True)
def _add(n, mean, chol, logdet, k, x, c, kappa0, zeta, work):
    # Each point weighs zeta (the likelihood's power), so c repeats of x weigh zeta c;
    # at zeta = 1 and c = 1 the textbook update. n counts the repeats.
    w = zeta * c
    kappa = kappa0 + zeta * n[k]
    scale = math.sqrt(w * kappa / (kappa + w))
    step = w / (kappa + w)
    mean_k = mean[k]
    for r in range(x.size):
        diff = x[r] - mean_k[r]
        work[r] = diff * scale
        mean_k[r] += step * diff
    ratio = _chol_rank1(chol[k], work, 1.0)
    n[k] += c
    logdet[k] += math.log(ratio)


@njit(cache=True)
def _remove(n, mean, chol, logdet, k, x, c, kappa0, mu0, chol0, logdet0, zeta, work):
    if n[k] == c:
        n[k] = 0
        mean[k] = mu0
        chol[k] = chol0
        logdet[k] = logdet0
        return True
    w = zeta * c
    kappa = kappa0 + zeta * n[k]
    scale = math.sqrt(w * (kappa - w) / kappa)
    mean_k = mean[k]
    for r in range(x.size):
        without = (kappa * mean_k[r] - w * x[r]) / (kappa - w)
        work[r] = (x[r] - without) * scale
        mean_k[r] = without
    ratio = _chol_rank1(chol[k], work, -1.0)
    n[k] -= c
    if ratio <= 0.0:
        return False
    logdet[k] += math.log(ratio)
    return True


# Reassociation lets LLVM vectorise the triangular solve's dot products; the solve
# sees only finite numbers, so the flags that assume no inf or nan are left off.
_FAST = {"reassoc", "contract", "nsz", "arcp"}


@njit(cache=True)
def _log_pred(n_k, mean_k, chol_k, logdet_k, x, c, kappa0, nu0, zeta, steps, z):
    """log posterior predictive of c repeats of x under one component: Student-t at
    zeta = 1 and c = 1, else the ratio of the tempered marginals with and without them
    (`steps`: gamma_steps; `z`: scratch of length d)."""
    if zeta != 1.0 or c != 1:
        return _log_pred_tempered(n_k, mean_k, chol_k, logdet_k, x, c, kappa0, nu0, zeta,
                                  steps, z)  # fmt: skip
    d = x.size
    kappa = kappa0 + n_k
    df = nu0 + n_k - d + 1.0
    c = (kappa + 1.0) / (kappa * df)  # shape matrix = c * psi_n
    maha = _maha(mean_k, chol_k, x, z) / c
    return (
        math.lgamma(0.5 * (df + d)) - math.lgamma(0.5 * df) - 0.5 * d * math.log(df * math.pi)
        - 0.5 * (d * math.log(c) + logdet_k) - 0.5 * (df + d) * math.log1p(maha / df)
    )  # fmt: skip


@njit(cache=True, fastmath=_FAST)
def _maha(mean_k, chol_k, x, z):
    """(x - mean)^T psi^-1 (x - mean) for psi = chol chol^T (`z`: scratch of length d)."""
    d = x.size
    total = 0.0
    for r in range(d):  # forward substitution: z = L^-1 (x - mean)
        acc = x[r] - mean_k[r]
        for s in range(r):
            acc -= chol_k[r, s] * z[s]
        v = acc / chol_k[r, r]
        z[r] = v
        total += v * v
    return total


@njit(cache=True)
def _log_pred_tempered(n_k, mean_k, chol_k, logdet_k, x, c, kappa0, nu0, zeta, steps, z):
    d = x.size
    w = zeta * c
    kappa = kappa0 + zeta * n_k
    nu = nu0 + zeta * n_k
    grown = kappa + w
    logdet_new = logdet_k + math.log1p(w * kappa / grown * _maha(mean_k, chol_k, x, z))
    total = -0.5 * w * d * math.log(math.pi) + 0.5 * d * (math.log(kappa) - math.log(grown))
    total += 0.5 * nu * logdet_k - 0.5 * (nu + w) * logdet_new
    # The multigamma ratio depends on n_k and c alone; looked up, as its 2d lgamma
    # calls made this predictive 3.3 times the Student-t's cost.
    if c == 1:
        return total + steps[n_k]
    for m in range(n_k, n_k + c):
        total += steps[m]
    return total


def gamma_steps(d: int, nu0: float, zeta: float, n_max: int) -> Array:
    """steps[n] = log Gamma_d((nu0 + zeta (n + 1)) / 2) - log Gamma_d((nu0 + zeta n) / 2),
    for n = 0..n_max (the tempered predictive's multigamma ratio)."""
    nu = nu0 + zeta * np.arange(n_max + 1, dtype=np.float64)[:, None] - np.arange(d)[None, :]
    return np.ascontiguousarray((gammaln(0.5 * (nu + zeta)) - gammaln(0.5 * nu)).sum(axis=1))


@njit(cache=True)
def _index_active(active, idx):
    """idx[:m] <- the active slots in increasing order; returns m and the first free slot."""
    m = 0
    free = -1
    for j in range(active.size):
        if active[j]:
            idx[m] = j
            m += 1
        elif free < 0:
            free = j
    return m, free


@njit(cache=True)
def _gibbs_sweep(x, mult, labels, order, uniforms, n, atoms, mean, chol, logdet, active, kappa0,
                 nu0, mu0, chol0, logdet0, log_alpha, prior_pred, zeta, steps):  # fmt: skip
    """One sweep of single-site collapsed Gibbs over the distinct points (x, each
    repeated mult times; n counts repeats, atoms distinct points, which the CRP
    counts); returns False on a numerical failure."""
    # Only the active slots are visited, in slot order (a few dozen of 1,024); the list
    # is rebuilt when a component empties or opens, which is rare.
    z = np.empty(x.shape[1])
    work = np.empty(x.shape[1])
    idx = np.empty(n.size, dtype=np.int64)
    weight = np.empty(n.size)
    m, free = _index_active(active, idx)
    for t in range(order.size):
        i = order[t]
        k = labels[i]
        c = mult[i]
        if not _remove(n, mean, chol, logdet, k, x[i], c, kappa0, mu0, chol0, logdet0, zeta,
                       work):  # fmt: skip
            return False
        atoms[k] -= 1
        if n[k] == 0:
            active[k] = False
            m, free = _index_active(active, idx)
        top = -np.inf
        for a in range(m):
            j = idx[a]
            weight[a] = math.log(atoms[j]) + _log_pred(
                n[j], mean[j], chol[j], logdet[j], x[i], c, kappa0, nu0, zeta, steps, z
            )
            top = max(top, weight[a])
        fresh = log_alpha + prior_pred[i] if free >= 0 else -np.inf
        top = max(top, fresh)
        total = 0.0
        for a in range(m):
            weight[a] = math.exp(weight[a] - top)
            total += weight[a]
        fresh = math.exp(fresh - top)
        total += fresh
        target = uniforms[t] * total
        pick = -1
        last = -1
        acc = 0.0
        for a in range(m):
            if weight[a] > 0:
                last = idx[a]
                acc += weight[a]
                if acc >= target:
                    pick = last
                    break
        if pick < 0:
            if free >= 0 and fresh > 0:
                pick = free
                active[pick] = True
                m, free = _index_active(active, idx)
            else:  # round-off left the target past the last weight
                pick = last
        _add(n, mean, chol, logdet, pick, x[i], c, kappa0, zeta, work)
        atoms[pick] += 1
        labels[i] = pick
    return True


@njit(cache=True)
def _allocate(x, mult, i, j, others, fixed_side, uniforms, kappa0, nu0, mu0, chol0, logdet0,
              zeta, steps):  # fmt: skip
    """Sequential allocation of `others` between the components of i and of j (the
    distinct points, each repeated mult times; the CRP counts distinct points).

    With `fixed_side` empty the sides are sampled (a split proposal); otherwise
    they are those given (the reverse move of a merge). Returns (side, log q) and the
    two sides' final statistics (n, mean, chol, logdet), the side of i first.
    """
    d = x.shape[1]
    n = np.zeros(2, dtype=np.int64)
    atoms = np.ones(2)
    mean = np.empty((2, d))
    chol = np.empty((2, d, d))
    logdet = np.empty(2)
    for s in range(2):
        mean[s] = mu0
        chol[s] = chol0
        logdet[s] = logdet0
    z = np.empty(d)
    work = np.empty(d)
    _add(n, mean, chol, logdet, 0, x[i], mult[i], kappa0, zeta, work)
    _add(n, mean, chol, logdet, 1, x[j], mult[j], kappa0, zeta, work)
    side = np.empty(others.size, dtype=np.bool_)
    log_q = 0.0
    for t in range(others.size):
        p = others[t]
        c = mult[p]
        la = math.log(atoms[0]) + _log_pred(n[0], mean[0], chol[0], logdet[0], x[p], c, kappa0,
                                            nu0, zeta, steps, z)  # fmt: skip
        lb = math.log(atoms[1]) + _log_pred(n[1], mean[1], chol[1], logdet[1], x[p], c, kappa0,
                                            nu0, zeta, steps, z)  # fmt: skip
        top = max(la, lb)
        log_norm = top + math.log(math.exp(la - top) + math.exp(lb - top))
        if fixed_side.size:
            side[t] = fixed_side[t]
        else:
            side[t] = uniforms[t] < math.exp(la - log_norm)
        log_q += (la if side[t] else lb) - log_norm
        s = 0 if side[t] else 1
        _add(n, mean, chol, logdet, s, x[p], c, kappa0, zeta, work)
        atoms[s] += 1.0
    return side, log_q, n, mean, chol, logdet


# --------------------------------------------------------------- the model
@dataclass
class NormalWishart:
    """Base measure: mu0 (d,), kappa0 > 0, nu0 > d - 1, psi0 (d, d) positive definite."""

    mu0: Array
    kappa0: float
    nu0: float
    psi0: Array
    chol0: Array = field(init=False)
    logdet0: float = field(init=False)

    def __post_init__(self) -> None:
        d = self.mu0.size
        if not self.kappa0 > 0 or not self.nu0 > d - 1:
            raise ValueError(f"need kappa0 > 0 and nu0 > d - 1 = {d - 1}")
        self.mu0 = np.ascontiguousarray(self.mu0, dtype=np.float64)
        self.chol0 = np.ascontiguousarray(np.linalg.cholesky(self.psi0), dtype=np.float64)
        self.logdet0 = float(_logdet(self.chol0))

    @property
    def dim(self) -> int:
        return int(self.mu0.size)

    def kernel_args(self) -> tuple[float, Array, Array, float]:
        return float(self.kappa0), self.mu0, self.chol0, self.logdet0


def chol_update(lower: Array, v: Array, *, sign: float = 1.0) -> Array:
    """Cholesky factor of L L^T + sign v v^T (a new array), in O(d^2)."""
    out = np.array(lower, dtype=np.float64)
    if _chol_rank1(out, np.array(v, dtype=np.float64), float(sign)) <= 0.0:
        raise np.linalg.LinAlgError("downdate would make the matrix indefinite")
    return out


class Component:
    """One component's sufficient statistics, on the same kernels the sampler runs."""

    def __init__(self, prior: NormalWishart, *, zeta: float = 1.0) -> None:
        self.prior = prior
        self.zeta = float(zeta)  # the likelihood's power: each point weighs zeta
        self._n = np.zeros(1, dtype=np.int64)
        self._mean = prior.mu0.copy()[None, :]
        self._chol = prior.chol0.copy()[None, :, :]
        self._logdet = np.array([prior.logdet0])

    n = property(lambda self: int(self._n[0]))
    mean = property(lambda self: self._mean[0])
    chol = property(lambda self: self._chol[0])
    logdet = property(lambda self: float(self._logdet[0]))

    def add(self, x: Array, repeats: int = 1) -> None:
        _add(
            self._n,
            self._mean,
            self._chol,
            self._logdet,
            0,
            np.asarray(x, np.float64),
            repeats,
            self.prior.kappa0,
            self.zeta,
            np.empty(self.prior.dim),
        )

    def remove(self, x: Array, repeats: int = 1) -> None:
        if self.n < repeats:
            raise ValueError("component holds fewer points")
        kappa0, mu0, chol0, logdet0 = self.prior.kernel_args()
        if not _remove(self._n, self._mean, self._chol, self._logdet, 0, np.asarray(x, np.float64),
                       repeats, kappa0, mu0, chol0, logdet0, self.zeta,
                       np.empty(self.prior.dim)):  # fmt: skip
            raise np.linalg.LinAlgError("downdate lost positive definiteness")

    def log_predictive(self, x: Array, repeats: NDArray[np.int64] | None = None) -> Array:
        """log posterior predictive of the rows of `x` (Student-t at zeta = 1), or of
        each row repeated as often as `repeats` says."""
        rows = np.atleast_2d(np.asarray(x, dtype=np.float64))
        reps = np.ones(rows.shape[0], np.int64) if repeats is None else np.asarray(repeats)
        p = self.prior
        steps = _steps_for(p, self.zeta, self.n + int(reps.max()), repeats=bool(reps.max() > 1))
        z = np.empty(rows.shape[1])
        return np.array([_log_pred(self.n, self.mean, self.chol, self.logdet, r, int(c),
                                   p.kappa0, p.nu0, self.zeta, steps, z)
                         for r, c in zip(rows, reps, strict=True)])  # fmt: skip

    def log_marginal(self) -> float:
        return _log_marginal_stats(self.n, self.logdet, self.prior, zeta=self.zeta)

    def covariance(self) -> Array:
        """Posterior mean of the component covariance."""
        dof = self.prior.nu0 + self.zeta * self.n - self.prior.dim - 1.0
        return (self.chol @ self.chol.T) / max(dof, 1e-9)


def _steps_for(prior: NormalWishart, zeta: float, n_max: int, *, repeats: bool = False) -> Array:
    """gamma_steps up to n_max, or an empty table where the Student-t needs none
    (zeta = 1 and no point repeated)."""
    if zeta == 1.0 and not repeats:
        return np.zeros(0)
    return gamma_steps(prior.dim, prior.nu0, zeta, n_max)


def _multigamma_ratio(nu: float, nu0: float, d: int) -> float:
    """log Gamma_d(nu / 2) - log Gamma_d(nu0 / 2): the pi terms cancel. scipy's
    multigammaln builds a list per call: 7% of a chain's time in a profile."""
    half = 0.5 * np.arange(d)
    return float(gammaln(0.5 * nu - half).sum() - gammaln(0.5 * nu0 - half).sum())


def _log_marginal_stats(n: int, logdet_n: float, prior: NormalWishart, *,
                        zeta: float = 1.0) -> float:  # fmt: skip
    d = prior.dim
    m = zeta * n  # the points' total weight
    kappa, nu = prior.kappa0 + m, prior.nu0 + m
    return float(
        -0.5 * m * d * np.log(np.pi) + 0.5 * d * (np.log(prior.kappa0) - np.log(kappa))
        + 0.5 * prior.nu0 * prior.logdet0 - 0.5 * nu * logdet_n
        + _multigamma_ratio(nu, prior.nu0, d)
    )  # fmt: skip


def _stats_from_points(points: Array, prior: NormalWishart, *, zeta: float = 1.0,
                       repeats: NDArray[np.int64] | None = None,
                       ) -> tuple[int, Array, Array]:  # fmt: skip
    """(n, posterior mean, Cholesky factor of psi_n) computed afresh from the points,
    each weighing zeta (each row `repeats` times: n counts the repeats)."""
    if repeats is None:
        n = points.shape[0]
        sums, products = points.sum(axis=0), points.T @ points
    else:
        n = int(repeats.sum())
        sums, products = repeats @ points, (points.T * repeats) @ points
    kappa = prior.kappa0 + zeta * n
    mean = (prior.kappa0 * prior.mu0 + zeta * sums) / kappa
    psi = (
        prior.psi0
        + zeta * products
        + prior.kappa0 * np.outer(prior.mu0, prior.mu0)
        - kappa * np.outer(mean, mean)
    )
    return n, mean, np.linalg.cholesky(0.5 * (psi + psi.T))


def _merged_chol(prior: NormalWishart, n: NDArray[np.int64], mean: Array, chol: Array, *,
                 zeta: float = 1.0) -> tuple[int, Array, Array]:  # fmt: skip
    """`_stats_from_points` of the union of two components' points, from the two
    components' statistics alone: each psi_k = psi0 + zeta S_k + kappa0 mu0 mu0^T -
    kappa_k m_k m_k^T gives its scatter zeta S_k, and the union's is their sum."""
    total = int(n[0] + n[1])
    kappa_k = prior.kappa0 + zeta * n.astype(np.float64)
    kappa = prior.kappa0 + zeta * total
    prior_term = prior.psi0 + prior.kappa0 * np.outer(prior.mu0, prior.mu0)
    scatter = sum(
        chol[k] @ chol[k].T - prior_term + kappa_k[k] * np.outer(mean[k], mean[k])
        for k in range(2)
    )
    sums = kappa_k[:, None] * mean - prior.kappa0 * prior.mu0  # zeta times each side's sum
    merged_mean = (prior.kappa0 * prior.mu0 + sums.sum(axis=0)) / kappa
    psi = prior_term + scatter - kappa * np.outer(merged_mean, merged_mean)
    return total, merged_mean, np.linalg.cholesky(0.5 * (psi + psi.T))


def log_marginal(points: Array, prior: NormalWishart, *, zeta: float = 1.0) -> float:
    """log of one component's marginal likelihood of `points`, the likelihood raised to
    the power zeta (1: the textbook marginal), from its sufficient statistics."""
    n, _, chol = _stats_from_points(np.atleast_2d(points), prior, zeta=zeta)
    return _log_marginal_stats(n, float(_logdet(chol)), prior, zeta=zeta)


def repeat_ess_power(x: Array) -> float:
    """n_eff / n for points that repeat: Kish's effective sample size of the distinct
    points weighted by how often each occurs, n_eff = n^2 / sum(count^2).

    Trip ends that share a link share one point of the embedding: they say where
    that link is once, not as often as they occur. As a likelihood power
    (`likelihood_power`) it gives all the points together the weight n_eff.
    """
    _, counts = np.unique(np.asarray(x), axis=0, return_counts=True)
    return float(counts.sum() / np.square(counts, dtype=np.float64).sum())


def default_prior(x: Array, *, kappa0: float | None = None, nu0: float | None = None,
                  mu0: Array | None = None, psi0: Array | None = None,
                  cov_shrink: float = 20.0) -> NormalWishart:  # fmt: skip
    """The data-driven defaults of the module docstring, for any hyper-parameter left None."""
    d = x.shape[1]
    nu = float(2 * (d + 2)) if nu0 is None else float(nu0)
    if psi0 is None:
        cov = np.atleast_2d(np.cov(x, rowvar=False)) + 1e-9 * np.eye(d)
        psi0 = cov / cov_shrink * (nu - d - 1.0)
    return NormalWishart(
        x.mean(axis=0) if mu0 is None else np.asarray(mu0, dtype=np.float64),
        0.01 if kappa0 is None else float(kappa0), nu, np.asarray(psi0, dtype=np.float64),
    )  # fmt: skip


def escobar_west_alpha(alpha: float, k: int, n: int, *, shape: float, rate: float,
                       rng: np.random.Generator) -> float:  # fmt: skip
    """One draw of the concentration given K components over n points (Escobar and
    West 1995, eq. 13-14), under a Gamma(shape, rate) prior; `alpha` is the last draw."""
    eta = rng.beta(alpha + 1.0, n)
    post_rate = rate - math.log(eta)
    odds = (shape + k - 1.0) / (n * post_rate)
    extra = 1.0 if rng.random() * (1.0 + odds) < odds else 0.0
    return float(rng.gamma(shape + k - 1.0 + extra, 1.0 / post_rate))


def scale_log_density(log_s: float, scatters: list[tuple[float, Array]], base: Array,
                      nu0: float) -> float:  # fmt: skip
    """log p(labels' data | psi0 = s base) up to terms free of s, under a flat prior on
    log s. `scatters` holds each component's (weight, psi_n - psi0), which s does not
    change; the weight is its points' count times the likelihood's power."""
    s = math.exp(log_s)
    psi0 = s * base
    logdet0 = float(np.linalg.slogdet(psi0)[1])
    total = 0.0
    for weight, extra in scatters:
        total += 0.5 * nu0 * logdet0 - 0.5 * (nu0 + weight) * float(
            np.linalg.slogdet(psi0 + extra)[1]
        )
    return total


def component_scatters(x: Array, labels: NDArray[np.int64], prior: NormalWishart, *,
                       zeta: float = 1.0, repeats: NDArray[np.int64] | None = None,
                       ) -> list[tuple[float, Array]]:  # fmt: skip
    """Each component's (weight, psi_n - psi0): its scatter plus the pull of its mean to
    mu0, each point weighing zeta (each row `repeats` times)."""
    out = []
    for k in np.unique(labels):
        own = labels == k
        pts = x[own]
        if repeats is None:
            c, mean = np.ones(pts.shape[0]), pts.mean(axis=0)
        else:
            c = np.asarray(repeats[own], np.float64)
            mean = c @ pts / c.sum()
        weight = zeta * c.sum()
        centred = pts - mean
        dm = mean - prior.mu0
        shift = prior.kappa0 * weight / (prior.kappa0 + weight) * np.outer(dm, dm)
        scatter = centred.T @ centred if repeats is None else (centred.T * c) @ centred
        out.append((weight, zeta * scatter + shift))
    return out


def sample_log_scale(log_s: float, scatters: list[tuple[float, Array]], base: Array, nu0: float,
                     *, rng: np.random.Generator, steps: int = 20, step: float = 0.05
                     ) -> float:  # fmt: skip
    """Random-walk Metropolis on log s for `steps` proposals; the last state."""
    current = scale_log_density(log_s, scatters, base, nu0)
    for _ in range(steps):
        proposal = log_s + step * rng.standard_normal()
        value = scale_log_density(proposal, scatters, base, nu0)
        if math.log(rng.random()) < value - current:
            log_s, current = proposal, value
    return log_s


def _distinct(points: Array, *, grouped: bool
              ) -> tuple[Array, NDArray[np.int64], NDArray[np.int64]]:  # fmt: skip
    """(distinct rows in order of first appearance, how often each occurs, each point's
    row); with `grouped` False every point is a row of its own."""
    if not grouped:
        n = points.shape[0]
        return points, np.ones(n, np.int64), np.arange(n)
    _, first, inverse, counts = np.unique(points, axis=0, return_index=True,
                                          return_inverse=True, return_counts=True)  # fmt: skip
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return (np.ascontiguousarray(points[first[order]]), counts[order].astype(np.int64),
            rank[inverse.ravel()].astype(np.int64))  # fmt: skip


class DPGMM:
    """DP Gaussian mixture, collapsed Gibbs with split-merge (scikit-learn conventions).

    Parameters
    ----------
    alpha : CRP concentration (eq. 11).
    kappa0, nu0, mu0, psi0, cov_shrink : Normal-Wishart base measure (defaults: module docstring).
    n_sweeps : Gibbs sweeps over all points.
    split_merge : split-merge proposals after each sweep.
    init : "kmeans" (over-clustering with `n_init_clusters`) or "single" (one component).
    sample_alpha : draw alpha after each sweep under a Gamma(`alpha_prior`) prior
        (shape, rate); `alpha` is then the chain's first value.
    sample_scale : draw the prior scale after each sweep (log-uniform prior);
        `cov_shrink` is then the chain's first value.
    likelihood_power : zeta in (0, 1], the power each point's likelihood is raised
        to (a coarsened posterior, Miller and Dunson 2019): each point weighs zeta
        in its component's statistics while the CRP still counts it once, so
        fewer, broader components pay. 1 is the plain posterior.
    group_repeats : points that repeat (trip ends on one link) move together: the
        chain runs over the distinct points, each weighing zeta times its repeats in
        the likelihood and once in the CRP, so that sampling more of the same points
        leaves the partition prior counting what is distinct. False: each point on
        its own (the paper's).
    """

    def __init__(
        self, *, alpha: float = 1.0, kappa0: float | None = None, nu0: float | None = None,
        mu0: Array | None = None, psi0: Array | None = None, cov_shrink: float = 20.0,
        n_sweeps: int = 30, split_merge: int = 150, init: str = "kmeans", n_init_clusters: int = 60,
        random_state: int | None = None, sample_alpha: bool = False,
        alpha_prior: tuple[float, float] = (1.0, 1.0), sample_scale: bool = False,
        likelihood_power: float = 1.0, group_repeats: bool = False,
    ) -> None:  # fmt: skip
        if not 0.0 < likelihood_power <= 1.0:
            raise ValueError(f"likelihood_power must be in (0, 1], got {likelihood_power}")
        self.likelihood_power = float(likelihood_power)
        self.group_repeats = group_repeats
        self.alpha = alpha
        self.sample_alpha = sample_alpha
        self.alpha_prior = alpha_prior
        self.sample_scale = sample_scale
        self.kappa0 = kappa0
        self.nu0 = nu0
        self.mu0 = mu0
        self.psi0 = psi0
        self.cov_shrink = cov_shrink
        self.n_sweeps = n_sweeps
        self.split_merge = split_merge
        self.init = init
        self.n_init_clusters = n_init_clusters
        self.random_state = random_state

    # ------------------------------------------------------------ fitting
    def fit(self, x: Array, *, progress: bool = False) -> DPGMM:
        """Run the chain on the points `x` (n, d); the last sample's partition is kept."""
        # One BLAS thread: the sampler's products are small, and on a busy machine
        # OpenBLAS's threads spin against each other (131 ms against 2 ms for one
        # 4,000 x 18 scatter, docs/partition.md).
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(x, progress=progress)

    def _fit(self, points: Array, *, progress: bool) -> DPGMM:
        points = np.ascontiguousarray(points, dtype=np.float64)
        self._check(points)
        rng = np.random.default_rng(self.random_state)
        # The prior is the points' (repeats and all), whether or not they move together.
        prior = default_prior(points, kappa0=self.kappa0, nu0=self.nu0, mu0=self.mu0,
                              psi0=self.psi0, cov_shrink=self.cov_shrink)  # fmt: skip
        self.prior_ = prior
        x, mult, point_atom = _distinct(points, grouped=self.group_repeats)
        slots = min(MAX_COMPONENTS, x.shape[0])
        self._x = x
        self._mult = mult
        # How often each of the chain's points repeats, or None if none does.
        self._repeats = mult if mult.max() > 1 else None
        self._n = np.zeros(slots, dtype=np.int64)
        self._atoms = np.zeros(slots, dtype=np.int64)
        self._mean = np.tile(prior.mu0, (slots, 1))
        self._chol = np.tile(prior.chol0, (slots, 1, 1))
        self._logdet = np.full(slots, prior.logdet0)
        self._active = np.zeros(slots, dtype=np.bool_)
        self._labels = self._initial_labels(x, rng)
        for k in np.unique(self._labels):
            self._set(k, np.flatnonzero(self._labels == k))
        zeta = self.likelihood_power
        # nu0 stays, whatever psi0 does
        self._steps = _steps_for(prior, zeta, points.shape[0], repeats=self._repeats is not None)
        prior_pred = self._prior_predictive()
        self.alpha_ = float(self.alpha)
        # psi0 = s * base; s is 1 / cov_shrink unless psi0 was given.
        base = prior.psi0 * self.cov_shrink
        log_s = -math.log(self.cov_shrink)
        self.trace_: list[dict[str, float]] = []
        # Each sweep's labels (of the distinct points, as slot numbers), for the posterior.
        self.label_trace_ = np.zeros((self.n_sweeps, x.shape[0]), dtype=np.int32)
        self.split_merge_accepted_ = 0
        self._sweeps(x, base, log_s, prior_pred, rng=rng, progress=progress)
        self._compact()
        self.labels_ = self._labels[point_atom]
        self.label_trace_ = self.label_trace_[:, point_atom]
        self.n_clusters_ = int(self._active.sum())
        self.counts_ = self._n[: self.n_clusters_].copy()
        self.weights_ = self.counts_ / self.counts_.sum()
        self.means_ = self._mean[: self.n_clusters_].copy()
        self.covariances_ = np.array(
            [self._component(k).covariance() for k in range(self.n_clusters_)]
        )
        return self

    def _sweeps(self, x: Array, base: Array, log_s: float, prior_pred: Array, *,
                rng: np.random.Generator, progress: bool) -> None:  # fmt: skip
        """The chain: each sweep a Gibbs pass, the split-merge moves, then alpha and the
        prior scale where they are sampled; one row of `trace_` per sweep."""
        from tqdm import tqdm

        zeta = self.likelihood_power
        for sweep in tqdm(range(self.n_sweeps), desc="DPGMM sweeps", disable=not progress):
            kappa0, mu0, chol0, logdet0 = self.prior_.kernel_args()
            ok = _gibbs_sweep(
                x, self._mult, self._labels, rng.permutation(x.shape[0]), rng.random(x.shape[0]),
                self._n, self._atoms, self._mean, self._chol, self._logdet, self._active, kappa0,
                float(self.prior_.nu0), mu0, chol0, logdet0, math.log(self.alpha_), prior_pred,
                zeta, self._steps,
            )  # fmt: skip
            if not ok:
                self._refresh()  # round-off broke a downdate: recompute every component
            for _ in range(self.split_merge):
                self.split_merge_accepted_ += self._split_merge(rng)
            k_now = int(self._active.sum())
            row: dict[str, float] = {"sweep": sweep, "K": k_now}
            if self.sample_alpha:
                shape, rate = self.alpha_prior
                # x holds the distinct points: what the CRP counts.
                self.alpha_ = escobar_west_alpha(self.alpha_, k_now, x.shape[0], shape=shape,
                                                 rate=rate, rng=rng)  # fmt: skip
                row["alpha"] = self.alpha_
            if self.sample_scale:
                scatters = component_scatters(x, self._labels, self.prior_, zeta=zeta,
                                              repeats=self._repeats)  # fmt: skip
                log_s = sample_log_scale(log_s, scatters, base, float(self.prior_.nu0), rng=rng)
                self._rescale(math.exp(log_s) * base)
                prior_pred = self._prior_predictive()
                row["cov_shrink"] = math.exp(-log_s)
            row["log_joint"] = self.log_joint()
            self.trace_.append(row)
            self.label_trace_[sweep] = self._labels

    @staticmethod
    def _check(x: Array) -> None:
        if x.ndim != 2 or x.shape[0] < 2:
            raise ValueError("need a 2-D array of at least two points")
        if not np.all(np.isfinite(x)):
            raise ValueError("points must be finite")
        if x.shape[0] <= x.shape[1]:
            raise ValueError(
                f"{x.shape[0]} points in {x.shape[1]} dimensions: need more points than dims"
            )
        if np.allclose(x, x[0]):
            raise ValueError("all points are identical: there is nothing to cluster")

    def _prior_predictive(self) -> Array:
        """Each of the chain's points' (and its repeats') predictive under the prior."""
        return Component(self.prior_, zeta=self.likelihood_power).log_predictive(
            self._x, self._repeats)

    def _initial_labels(self, x: Array, rng: np.random.Generator) -> NDArray[np.int64]:
        if self.init == "single":
            return np.zeros(x.shape[0], dtype=np.int64)
        if self.init != "kmeans":
            raise ValueError(f"unknown init {self.init!r}")
        from sklearn.cluster import KMeans

        k = min(self.n_init_clusters, x.shape[0], self._n.size)
        labels = KMeans(k, n_init=1, random_state=int(rng.integers(2**31))).fit_predict(
            x, sample_weight=self._repeats)
        return np.unique(labels, return_inverse=True)[1].astype(np.int64)

    def _set(self, k: int, members: NDArray[np.int64]) -> None:
        """Slot k holds exactly `members` (statistics recomputed from the points)."""
        if members.size == 0:
            self._n[k], self._atoms[k], self._active[k] = 0, 0, False
            self._mean[k], self._chol[k], self._logdet[k] = (
                self.prior_.mu0,
                self.prior_.chol0,
                self.prior_.logdet0,
            )
            return
        reps = self._repeats
        n, mean, chol = _stats_from_points(
            self._x[members], self.prior_, zeta=self.likelihood_power,
            repeats=None if reps is None else reps[members])  # fmt: skip
        self._n[k], self._atoms[k], self._mean[k], self._chol[k] = n, members.size, mean, chol
        self._logdet[k] = _logdet(chol)
        self._active[k] = True
        self._labels[members] = k

    def _rescale(self, psi0: Array) -> None:
        """The base measure with a new psi0; every slot recomputed under it."""
        p = self.prior_
        self.prior_ = NormalWishart(p.mu0, p.kappa0, p.nu0, psi0)
        for k in np.flatnonzero(~self._active):
            self._set(int(k), np.empty(0, dtype=np.int64))
        self._refresh()

    def _refresh(self) -> None:
        for k in np.flatnonzero(self._active):
            self._set(int(k), np.flatnonzero(self._labels == k))

    def _compact(self) -> None:
        """Renumber the active slots 0..K-1."""
        order = np.flatnonzero(self._active)
        remap = np.full(self._n.size, -1, dtype=np.int64)
        remap[order] = np.arange(order.size)
        self._labels = remap[self._labels]
        for name in ("_n", "_atoms", "_mean", "_chol", "_logdet"):
            arr = getattr(self, name)
            arr[: order.size] = arr[order].copy()
        self._active[:] = False
        self._active[: order.size] = True

    def _component(self, k: int) -> Component:
        comp = Component(self.prior_, zeta=self.likelihood_power)
        comp._n[0], comp._mean[0], comp._chol[0], comp._logdet[0] = (
            self._n[k],
            self._mean[k],
            self._chol[k],
            self._logdet[k],
        )
        return comp

    def _split_merge(self, rng: np.random.Generator) -> bool:
        """One sequentially allocated split-merge proposal; True if accepted."""
        x, labels, prior = self._x, self._labels, self.prior_
        i, j = rng.choice(x.shape[0], size=2, replace=False)
        ki, kj = int(labels[i]), int(labels[j])
        same = ki == kj
        members = np.flatnonzero((labels == ki) | (labels == kj))
        others = rng.permutation(members[(members != i) & (members != j)])
        fixed = np.empty(0, dtype=np.bool_) if same else labels[others] == ki
        kappa0, mu0, chol0, logdet0 = prior.kernel_args()
        zeta = self.likelihood_power
        side, log_q, n2, mean2, chol2, logdet2 = _allocate(
            x, self._mult, i, j, others, fixed, rng.random(others.size), kappa0,
            float(prior.nu0), mu0,
            chol0, logdet0, zeta, self._steps,
        )  # fmt: skip
        with_i = np.concatenate([[i], others[side]])
        with_j = np.concatenate([[j], others[~side]])
        crp = (
            math.log(self.alpha_)
            + gammaln(with_i.size)
            + gammaln(with_j.size)
            - gammaln(members.size)
        )
        # The marginals come from the allocation's running statistics, not from the
        # points afresh: that was most of the move's time (a d x n product per side).
        likelihood = sum(_log_marginal_stats(int(n2[s]), float(logdet2[s]), prior, zeta=zeta)
                         for s in range(2))  # fmt: skip
        if same:  # the merged state is component ki as it stands
            n_all, logdet_all = int(self._n[ki]), float(self._logdet[ki])
        else:
            n_all, _, chol_all = _merged_chol(prior, n2, mean2, chol2, zeta=zeta)
            logdet_all = float(_logdet(chol_all))
        split_terms = crp + likelihood - _log_marginal_stats(n_all, logdet_all, prior, zeta=zeta)
        log_accept = split_terms - log_q if same else log_q - split_terms
        if math.log(rng.random()) >= log_accept:
            return False
        if same:
            free = np.flatnonzero(~self._active)
            if free.size == 0:
                return False
            self._set(ki, with_i)
            self._set(int(free[0]), with_j)
        else:
            self._set(kj, np.empty(0, dtype=np.int64))
            self._set(ki, members)
        return True

    # ------------------------------------------------------------ results
    def log_joint(self) -> float:
        """log p(labels) under the CRP (over the chain's distinct points) plus the
        components' log marginal likelihoods."""
        ks = np.flatnonzero(self._active)
        counts = self._atoms[ks].astype(np.float64)
        crp = (
            ks.size * math.log(self.alpha_)
            + gammaln(counts).sum()
            + gammaln(self.alpha_)
            - gammaln(counts.sum() + self.alpha_)
        )
        return float(
            crp
            + sum(
                _log_marginal_stats(int(self._n[k]), float(self._logdet[k]), self.prior_,
                                    zeta=self.likelihood_power)
                for k in ks
            )
        )

    def log_predictive(self, x: Array) -> Array:
        """(n, K) log posterior predictive of each point under each component."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return np.column_stack(
            [self._component(k).log_predictive(x) for k in range(self.n_clusters_)]
        )

    def predict(self, x: Array) -> NDArray[np.int64]:
        """The component of highest posterior predictive for each point."""
        return np.argmax(self.log_predictive(x), axis=1)
