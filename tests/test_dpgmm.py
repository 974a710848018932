"""The DPGMM collapsed Gibbs sampler: its predictive, its updates, and what it finds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import multivariate_t
from sklearn.metrics import adjusted_rand_score

from cosim.partition.dpgmm import DPGMM, Component, NormalWishart, chol_update, log_marginal


def _prior(d: int) -> NormalWishart:
    rng = np.random.default_rng(5)
    a = rng.normal(size=(d, d))
    return NormalWishart(rng.normal(size=d), 0.7, d + 3.0, a @ a.T + d * np.eye(d))


def _posterior(points: np.ndarray, prior: NormalWishart) -> tuple[np.ndarray, np.ndarray, float]:
    """The Normal-Wishart posterior's Student-t predictive, from the textbook formulas."""
    n, d = points.shape
    mean = points.mean(axis=0)
    scatter = (points - mean).T @ (points - mean)
    kappa, nu = prior.kappa0 + n, prior.nu0 + n
    mu = (prior.kappa0 * prior.mu0 + n * mean) / kappa
    psi = (
        prior.psi0
        + scatter
        + prior.kappa0 * n / kappa * np.outer(mean - prior.mu0, mean - prior.mu0)
    )
    df = nu - d + 1
    return mu, psi * (kappa + 1) / (kappa * df), df


def test_log_predictive_matches_scipy_multivariate_t() -> None:
    rng = np.random.default_rng(0)
    d = 4
    prior = _prior(d)
    points = rng.normal(size=(30, d)) * 3
    comp = Component(prior)
    for x in points:
        comp.add(x)
    queries = rng.normal(size=(8, d)) * 4
    loc, shape, df = _posterior(points, prior)
    np.testing.assert_allclose(
        comp.log_predictive(queries), multivariate_t(loc, shape, df=df).logpdf(queries)
    )
    # The empty component's predictive is the prior predictive.
    empty = Component(prior)
    loc0 = prior.mu0
    shape0 = prior.psi0 * (prior.kappa0 + 1) / (prior.kappa0 * (prior.nu0 - d + 1))
    expected = multivariate_t(loc0, shape0, df=prior.nu0 - d + 1).logpdf(queries)
    np.testing.assert_allclose(empty.log_predictive(queries), expected)


def test_rank_one_updates_against_a_fresh_cholesky() -> None:
    rng = np.random.default_rng(1)
    d = 6
    prior = _prior(d)
    points = rng.normal(size=(200, d)) * 5
    comp = Component(prior)
    members: list[int] = []
    for _ in range(3000):  # the log-determinant is carried by ratios: it must not drift
        if members and rng.random() < 0.45:
            comp.remove(points[members.pop(int(rng.integers(len(members))))])
        else:
            k = int(rng.integers(len(points)))
            comp.add(points[k])
            members.append(k)
    assert comp.n == len(members)
    loc, shape, df = _posterior(points[members], prior)
    kappa = prior.kappa0 + len(members)
    psi = shape * kappa * df / (kappa + 1)
    np.testing.assert_allclose(comp.chol @ comp.chol.T, psi, rtol=1e-8)
    np.testing.assert_allclose(comp.chol, np.linalg.cholesky(psi), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(comp.mean, loc)
    assert comp.logdet == pytest.approx(np.linalg.slogdet(psi)[1], rel=1e-10)


def test_chol_update_and_downdate() -> None:
    rng = np.random.default_rng(2)
    a = rng.normal(size=(5, 5))
    m = a @ a.T + np.eye(5)
    v = rng.normal(size=5)
    up = chol_update(np.linalg.cholesky(m), v)
    np.testing.assert_allclose(up @ up.T, m + np.outer(v, v))
    down = chol_update(up, v, sign=-1.0)
    np.testing.assert_allclose(down @ down.T, m)
    with pytest.raises(np.linalg.LinAlgError):
        chol_update(np.eye(2), np.array([2.0, 0.0]), sign=-1.0)


def test_marginal_likelihood_is_the_product_of_predictives() -> None:
    rng = np.random.default_rng(3)
    prior = _prior(3)
    points = rng.normal(size=(25, 3))
    comp = Component(prior)
    chain = 0.0
    for x in points:  # p(x_1..x_n) = prod_i p(x_i | x_<i)
        chain += comp.log_predictive(x)[0]
        comp.add(x)
    assert comp.log_marginal() == pytest.approx(chain)
    assert log_marginal(points, prior) == pytest.approx(chain)


def _blobs(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-25, 25, (5, 3))
    x = np.vstack([c + rng.normal(size=(60, 3)) for c in centres])
    return x, np.repeat(np.arange(5), 60)


@pytest.mark.parametrize("init", ["single", "kmeans"])
def test_recovers_well_separated_clusters(init: str) -> None:
    x, truth = _blobs()
    model = DPGMM(init=init, n_init_clusters=20, n_sweeps=12, split_merge=20, random_state=0).fit(x)
    assert adjusted_rand_score(truth, model.labels_) >= 0.9
    assert model.n_clusters_ == 5
    assert [t["K"] for t in model.trace_][-1] == 5
    assert model.means_.shape == (5, 3) and model.covariances_.shape == (5, 3, 3)
    assert model.weights_.sum() == pytest.approx(1.0)
    # New points go to the component they were drawn around.
    assert adjusted_rand_score(truth, model.predict(x)) >= 0.9


def test_the_chain_settles_from_above_and_below() -> None:
    x, _ = _blobs(1)
    above = DPGMM(
        init="kmeans", n_init_clusters=30, n_sweeps=25, split_merge=20, random_state=1
    ).fit(x)
    below = DPGMM(init="single", n_sweeps=25, split_merge=20, random_state=1).fit(x)
    k_above = [t["K"] for t in above.trace_]
    k_below = [t["K"] for t in below.trace_]
    assert k_above[0] > 5 and k_below[0] <= 5
    assert k_above[-1] == k_below[-1] == 5
    assert below.split_merge_accepted_ > 0


@pytest.mark.parametrize(
    ("x", "message"),
    [
        (np.ones((10, 3)), "identical"),
        (np.random.default_rng(0).normal(size=(3, 4)), "more points than dims"),
        (np.array([[0.0, np.nan], [1.0, 2.0], [3.0, 4.0]]), "finite"),
    ],
)
def test_degenerate_input(x: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DPGMM().fit(x)


def test_the_concentration_step_draws_from_the_exact_posterior() -> None:
    """Escobar-West against p(alpha | K, n) = Gamma(alpha) alpha^K G(alpha) / G(alpha + n),
    normalized by quadrature."""
    from scipy import integrate
    from scipy.special import gammaln

    from cosim.partition.dpgmm import escobar_west_alpha

    k, n, shape, rate = 7, 200, 2.0, 1.0

    def log_post(a: float) -> float:
        return float((shape - 1 + k) * np.log(a) - rate * a + gammaln(a) - gammaln(a + n))

    top = max(log_post(a) for a in np.linspace(0.05, 20, 400))
    norm = integrate.quad(lambda a: np.exp(log_post(a) - top), 0, 60, limit=200)[0]
    rng = np.random.default_rng(3)
    alpha, draws = 1.0, []
    for _ in range(20000):
        alpha = escobar_west_alpha(alpha, k, n, shape=shape, rate=rate, rng=rng)
        draws.append(alpha)
    draws_arr = np.array(draws[500:])
    mean = integrate.quad(lambda a: a * np.exp(log_post(a) - top), 0, 60, limit=200)[0] / norm
    assert draws_arr.mean() == pytest.approx(mean, rel=0.03)
    for q in (1.0, 1.5, 2.5):
        cdf = integrate.quad(lambda a: np.exp(log_post(a) - top), 0, q, limit=200)[0] / norm
        assert (draws_arr < q).mean() == pytest.approx(cdf, abs=0.02)


def test_the_scale_density_is_the_sum_of_the_component_marginals() -> None:
    """scale_log_density differs from a direct sum of log_marginal by a constant in s,
    and its Metropolis chain settles on the grid-normalized density."""
    from cosim.partition.dpgmm import component_scatters, sample_log_scale, scale_log_density

    x, truth = _blobs(2)
    d = x.shape[1]
    nu0 = d + 4.0
    base = np.cov(x, rowvar=False) * (nu0 - d - 1)
    prior = NormalWishart(x.mean(axis=0), 0.05, nu0, base / 20)
    scatters = component_scatters(x, truth, prior)

    def direct(log_s: float) -> float:
        at = NormalWishart(prior.mu0, prior.kappa0, nu0, np.exp(log_s) * base)
        return sum(log_marginal(x[truth == k], at) for k in np.unique(truth))

    grid = np.linspace(-7.0, 1.0, 161)
    ours = np.array([scale_log_density(g, scatters, base, nu0) for g in grid])
    reference = np.array([direct(g) for g in grid])
    assert np.ptp(ours - reference) < 1e-6 * np.abs(reference).max()
    weights = np.exp(ours - ours.max())
    grid_mean = float((grid * weights).sum() / weights.sum())
    rng = np.random.default_rng(4)
    log_s, chain = -3.0, []
    for _ in range(3000):
        log_s = sample_log_scale(log_s, scatters, base, nu0, rng=rng, steps=5, step=0.2)
        chain.append(log_s)
    grid_sd = float(np.sqrt(((grid - grid_mean) ** 2 * weights).sum() / weights.sum()))
    assert np.mean(chain[200:]) == pytest.approx(grid_mean, abs=max(0.2 * grid_sd, 0.01))


def test_a_chain_that_learns_its_hyperparameters() -> None:
    x, truth = _blobs()
    fixed = DPGMM(n_init_clusters=20, n_sweeps=3, split_merge=20, random_state=0).fit(x)
    assert set(fixed.trace_[0]) == {"sweep", "K", "log_joint"}
    model = DPGMM(n_init_clusters=20, n_sweeps=12, split_merge=20, random_state=0,
                  sample_alpha=True, sample_scale=True).fit(x)  # fmt: skip
    assert adjusted_rand_score(truth, model.labels_) >= 0.9
    alphas = [t["alpha"] for t in model.trace_]
    shrinks = [t["cov_shrink"] for t in model.trace_]
    assert len(set(alphas)) > 1 and len(set(shrinks)) > 1
    assert all(a > 0 for a in alphas) and all(s > 0 for s in shrinks)
    # The state stays consistent with the new prior: statistics recomputed from the points.
    k = int(model.labels_[0])
    members = x[model.labels_ == k]
    assert model._component(k).log_marginal() == pytest.approx(
        log_marginal(members, model.prior_), rel=1e-9
    )


def test_the_tempered_predictive_is_student_t_at_power_one() -> None:
    from cosim.partition.dpgmm import _log_pred, _log_pred_tempered, gamma_steps

    prior = _prior(4)
    comp = Component(prior)
    rng = np.random.default_rng(8)
    for x in rng.normal(size=(9, 4)):
        comp.add(x)
    steps = gamma_steps(4, prior.nu0, 1.0, comp.n)
    for x in rng.normal(size=(5, 4)) * 3:
        args = (comp.n, comp.mean, comp.chol, comp.logdet, x, 1, prior.kappa0, prior.nu0, 1.0,
                steps, np.empty(4))
        assert _log_pred_tempered(*args) == pytest.approx(_log_pred(*args), rel=1e-10)


def test_the_multigamma_steps_against_scipy() -> None:
    from scipy.special import multigammaln

    from cosim.partition.dpgmm import gamma_steps

    d, nu0, zeta = 5, 7.5, 0.3
    steps = gamma_steps(d, nu0, zeta, 40)
    for n in (0, 1, 17, 40):
        direct = multigammaln(0.5 * (nu0 + zeta * (n + 1)), d) - multigammaln(
            0.5 * (nu0 + zeta * n), d
        )
        assert steps[n] == pytest.approx(direct, rel=1e-12, abs=1e-12)
    from cosim.partition.dpgmm import _multigamma_ratio

    for nu, nu0_, dim in ((30.2, 7.5, 5), (4000.0, 20.0, 18), (3.1, 2.5, 2)):
        direct = multigammaln(0.5 * nu, dim) - multigammaln(0.5 * nu0_, dim)
        assert _multigamma_ratio(nu, nu0_, dim) == pytest.approx(direct, rel=1e-12)


def test_the_tempered_marginal_against_quadrature() -> None:
    """In one dimension, integrate prod_i N(x_i | mu, 1/lam)^zeta under the Normal-Gamma
    prior (lam ~ Gamma(nu0 / 2, rate psi0 / 2), mu ~ N(mu0, 1 / (kappa0 lam)))."""
    from scipy import integrate
    from scipy.stats import gamma, norm

    prior = NormalWishart(np.array([0.5]), 0.8, 3.0, np.array([[2.0]]))
    points = np.array([[0.1], [1.3], [-0.4]])
    zeta = 0.35

    def integrand(mu: float, lam: float) -> float:
        like = np.prod(norm.pdf(points[:, 0], mu, 1 / np.sqrt(lam)) ** zeta)
        return float(like * norm.pdf(mu, 0.5, 1 / np.sqrt(0.8 * lam))
                     * gamma.pdf(lam, 1.5, scale=2 / 2.0))  # fmt: skip

    value = integrate.dblquad(integrand, 0, 60, -30, 30, epsabs=1e-12)[0]
    assert log_marginal(points, prior, zeta=zeta) == pytest.approx(np.log(value), rel=1e-6)


def test_tempered_updates_agree_with_the_statistics_and_the_chain_rule() -> None:
    prior = _prior(3)
    zeta = 0.2
    points = np.random.default_rng(9).normal(size=(12, 3))
    comp = Component(prior, zeta=zeta)
    chain = 0.0
    for x in points:
        chain += comp.log_predictive(x)[0]
        comp.add(x)
    assert comp.log_marginal() == pytest.approx(chain, rel=1e-9)
    assert log_marginal(points, prior, zeta=zeta) == pytest.approx(chain, rel=1e-9)
    comp.remove(points[-1])
    assert comp.log_marginal() == pytest.approx(log_marginal(points[:-1], prior, zeta=zeta),
                                                rel=1e-9)  # fmt: skip
    assert log_marginal(points, prior, zeta=zeta) != pytest.approx(log_marginal(points, prior))


def test_a_tempered_chain_merges_whole_clusters() -> None:
    """A lower power makes broad components cheaper: clusters merge, none is split."""
    x, truth = _blobs(3)
    plain = DPGMM(n_init_clusters=20, n_sweeps=10, split_merge=20, random_state=0).fit(x)
    tempered = DPGMM(n_init_clusters=20, n_sweeps=10, split_merge=20, random_state=0,
                     likelihood_power=0.3).fit(x)  # fmt: skip
    assert adjusted_rand_score(truth, plain.labels_) >= 0.9
    assert tempered.n_clusters_ < plain.n_clusters_
    for k in range(5):  # each true cluster lies (almost) whole in one component
        assert np.bincount(tempered.labels_[truth == k]).max() >= 0.95 * 60
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="likelihood_power"):
            DPGMM(likelihood_power=bad)


def test_the_repeat_ess_power() -> None:
    from cosim.partition.dpgmm import repeat_ess_power

    distinct = np.arange(12.0).reshape(6, 2)
    assert repeat_ess_power(distinct) == pytest.approx(1.0)
    # Counts 3, 1, 1, 1 (n = 6): n_eff = 36 / 12 = 3, half the points.
    x = np.vstack([distinct[[0, 0, 0]], distinct[1:4]])
    assert repeat_ess_power(x) == pytest.approx(3.0 / 6.0)
    # One point repeated n times carries the weight of one.
    assert repeat_ess_power(np.ones((5, 3))) == pytest.approx(1.0 / 5.0)


@pytest.mark.parametrize("zeta", [1.0, 0.3])
def test_the_split_merge_statistics_against_the_points(zeta: float) -> None:
    """The split-merge move scores its two sides from the allocation's running
    statistics and the merged state from theirs: each must be the marginal of the
    same points computed afresh (the textbook posterior at zeta = 1)."""
    from cosim.partition.dpgmm import (
        _allocate,
        _logdet,
        _merged_chol,
        _stats_from_points,
        _steps_for,
    )

    prior = _prior(4)
    rng = np.random.default_rng(3)
    x = np.vstack([rng.normal(size=(15, 4)), rng.normal(3.0, 1.0, size=(10, 4))])
    others = np.arange(2, 25)
    kappa0, mu0, chol0, logdet0 = prior.kernel_args()
    steps = _steps_for(prior, zeta, x.shape[0])
    side, _, n2, mean2, chol2, logdet2 = _allocate(
        x, np.ones(x.shape[0], np.int64), 0, 1, others, np.empty(0, np.bool_),
        rng.random(others.size), kappa0, float(prior.nu0), mu0, chol0, logdet0, zeta, steps,
    )  # fmt: skip
    groups = [np.concatenate([[0], others[side]]), np.concatenate([[1], others[~side]])]
    for s, members in enumerate(groups):
        n, mean, chol = _stats_from_points(x[members], prior, zeta=zeta)
        assert n2[s] == n == members.size
        np.testing.assert_allclose(mean2[s], mean, rtol=1e-10, atol=1e-12)
        assert logdet2[s] == pytest.approx(_logdet(chol), rel=1e-10)
    n_all, mean_all, chol_all = _merged_chol(prior, n2, mean2, chol2, zeta=zeta)
    assert n_all == x.shape[0]
    n, mean, chol = _stats_from_points(x, prior, zeta=zeta)
    np.testing.assert_allclose(mean_all, mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(chol_all @ chol_all.T, chol @ chol.T, rtol=1e-9)
    if zeta == 1.0:  # and against the textbook posterior of the union
        _, shape, df = _posterior(x, prior)
        kappa = prior.kappa0 + x.shape[0]
        np.testing.assert_allclose(chol_all @ chol_all.T,
                                   shape * kappa * df / (kappa + 1), rtol=1e-9)  # fmt: skip


def _set_partitions(n: int) -> list[tuple[int, ...]]:
    """Every partition of range(n), as labels numbered in order of first appearance."""
    out: list[tuple[int, ...]] = [()]
    for _ in range(n):
        out = [(*p, k) for p in out for k in range(max(p, default=-1) + 2)]
    return out


def _canonical(labels: np.ndarray) -> tuple[int, ...]:
    seen: dict[int, int] = {}
    return tuple(seen.setdefault(int(v), len(seen)) for v in labels)


@pytest.mark.parametrize(("zeta", "grouped"), [(1.0, False), (0.4, False), (1.0, True),
                                              (0.4, True)])  # fmt: skip
def test_the_chain_samples_the_exact_posterior_over_partitions(zeta: float, grouped: bool) -> None:
    """Gibbs and split-merge together against the posterior by enumeration of all 52
    partitions of five distinct points: each component weighs alpha Gamma(its distinct
    points) times the tempered marginal of its points (checked against quadrature).
    Grouped, the five are repeated 3, 1, 2, 1 and 1 times and move with their repeats."""
    from scipy.special import gammaln

    prior = NormalWishart(np.zeros(2), 0.5, 4.0, 0.6 * np.eye(2))
    atoms = np.array([[0.0, 0.1], [0.3, -0.2], [1.4, 1.1], [1.7, 0.9], [0.8, 0.5]])
    mult = np.array([3, 1, 2, 1, 1]) if grouped else np.ones(5, np.int64)
    x = np.repeat(atoms, mult, axis=0)
    first = np.concatenate([[0], np.cumsum(mult)[:-1]])  # each atom's first point
    alpha = 0.8
    parts = _set_partitions(5)
    log_p = np.array([
        sum(math.log(alpha) + gammaln(np.sum(np.array(p) == k))
            + log_marginal(np.repeat(atoms, mult * (np.array(p) == k), axis=0), prior,
                           zeta=zeta) for k in set(p))
        for p in parts
    ])  # fmt: skip
    exact = np.exp(log_p - log_p.max())
    exact /= exact.sum()
    model = DPGMM(alpha=alpha, mu0=prior.mu0, kappa0=prior.kappa0, nu0=prior.nu0,
                  psi0=prior.psi0, n_sweeps=6_000, split_merge=2, init="single",
                  likelihood_power=zeta, group_repeats=grouped, random_state=4).fit(x)  # fmt: skip
    if grouped:  # repeats share their label in every sample
        assert all((row[first].repeat(mult) == row).all() for row in model.label_trace_)
    index = {p: i for i, p in enumerate(parts)}
    freq = np.bincount([index[_canonical(row[first])] for row in model.label_trace_[500:]],
                       minlength=len(parts)) / (model.n_sweeps - 500)  # fmt: skip
    # 6,000 sweeps come within about 0.03 in total variation.
    assert 0.5 * np.abs(freq - exact).sum() < 0.07


@pytest.mark.parametrize("init", ["single", "kmeans"])
def test_grouped_repeats_share_their_component(init: str) -> None:
    """With group_repeats, every copy of a point has its copies' label, the counts are
    of points (repeats and all), and well-separated groups are still found."""
    rng = np.random.default_rng(11)
    centres = np.array([[0.0, 0.0, 0.0], [9.0, 0.0, 0.0], [0.0, 9.0, 0.0]])
    distinct = np.vstack([c + rng.normal(size=(30, 3)) for c in centres])
    truth = np.repeat(np.arange(3), 30)
    reps = rng.integers(1, 6, size=distinct.shape[0])
    x = np.repeat(distinct, reps, axis=0)
    order = rng.permutation(x.shape[0])  # repeats need not be next to each other
    x, truth_x, row = x[order], np.repeat(truth, reps)[order], np.repeat(np.arange(90), reps)[order]
    # A point's copies make a tight cluster of their own worth more likelihood than the
    # prior's price (at power 1 a chain on these points, unshuffled, ended with 26
    # components): tempered to 0.25.
    model = DPGMM(n_sweeps=15, split_merge=10, init=init, n_init_clusters=8, random_state=2,
                  likelihood_power=0.25, group_repeats=True).fit(x)  # fmt: skip
    for r in range(90):
        assert np.unique(model.labels_[row == r]).size == 1
    assert model.counts_.sum() == x.shape[0]
    assert model.label_trace_.shape == (15, x.shape[0])
    assert adjusted_rand_score(truth_x, model.labels_) > 0.8  # 0.93-1.0 in these chains
