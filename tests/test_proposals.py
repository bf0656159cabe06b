import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handsearch.regressors.proposals import Empirical, Gaussian, GaussianMixture, _count_below


def integral_2d(proposal, lo=-12.0, hi=12.0, n=241):
    """Riemann sum of the density over a 2-D grid, for every batch entry."""
    g = np.linspace(lo, hi, n)
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
    pts = np.broadcast_to(pts, (*proposal.batch_shape, *pts.shape))
    return np.exp(proposal.log_prob(pts)).sum(axis=-1) * (g[1] - g[0]) ** 2


def test_gaussian_moments_and_density():
    mean = np.array([[0.0, 1.0], [2.0, -1.0], [0.5, 0.5]])
    std = np.array([[1.0, 0.5], [0.3, 2.0], [1.5, 1.0]])
    p = Gaussian(mean, std)
    s = p.sample(40000, 0)
    assert s.shape == (3, 40000, 2)
    np.testing.assert_allclose(s.mean(axis=1), mean, atol=0.03)
    np.testing.assert_allclose(s.std(axis=1), std, rtol=0.02)
    np.testing.assert_allclose(integral_2d(p), 1.0, atol=1e-3)
    from scipy.stats import multivariate_normal

    x = np.array([[0.3, 0.2]])
    expected = multivariate_normal(mean[1], np.diag(std[1] ** 2)).logpdf(x[0])
    assert p[1].log_prob(x)[0] == pytest.approx(expected)


def test_mixture_moments_density_and_batching():
    w = np.array([[0.2, 0.8], [0.5, 0.5]])
    means = np.array([[[-3.0, 0.0], [3.0, 1.0]], [[0.0, 0.0], [1.0, 4.0]]])
    stds = np.full((2, 2, 2), 0.7)
    p = GaussianMixture(w, means, stds)
    s = p.sample(60000, 1)
    np.testing.assert_allclose(s.mean(axis=1), p.mean, atol=0.04)
    assert np.mean(s[0, :, 0] > 0) == pytest.approx(0.8, abs=0.01)
    np.testing.assert_allclose(integral_2d(p), 1.0, atol=1e-3)
    np.testing.assert_allclose(p[1].mean, [0.5, 2.0])


def test_empirical_resamples_and_smooths():
    pts = np.array([[0.0, 0.0], [1.0, 1.0], [5.0, -2.0]])
    p = Empirical(pts, weights=[1.0, 1.0, 2.0])
    s = p.sample(20000, 2)
    assert set(map(tuple, s)) <= set(map(tuple, pts))
    assert np.mean(s[:, 0] == 5.0) == pytest.approx(0.5, abs=0.015)
    np.testing.assert_allclose(p.mean, [2.75, -0.75])
    with pytest.raises(ValueError, match="no density"):
        p.log_prob(np.zeros((1, 2)))
    smooth = Empirical(pts, weights=[1.0, 1.0, 2.0], bandwidth=0.8)
    np.testing.assert_allclose(integral_2d(smooth), 1.0, atol=1e-3)
    assert smooth.sample(10, 0).shape == (10, 2)


def test_seeded_sampling_and_errors():
    p = Gaussian(np.zeros(3), 1.0)
    np.testing.assert_array_equal(p.sample(5, 7), p.sample(5, 7))
    with pytest.raises(ValueError, match="positive"):
        Gaussian(np.zeros(3), 0.0)
    with pytest.raises(ValueError, match=r"\(\*batch_shape, n, dim\)"):
        p.log_prob(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="weights must have shape"):
        GaussianMixture(np.ones(3), np.zeros((2, 3)), 1.0)
    with pytest.raises(ValueError, match=">= 0"):
        p.sample(-1, 0)


def test_independent_blocks_concatenate_and_sum():
    from handsearch.regressors.proposals import Independent

    a = Gaussian(np.zeros((2, 3)), 1.0)
    b = Empirical(np.ones((2, 4, 2)), bandwidth=0.5)
    p = Independent([a, b])
    assert p.dim == 5 and p.batch_shape == (2,)
    assert p.sample(7, 0).shape == (2, 7, 5)
    x = p.sample(3, 1)
    np.testing.assert_allclose(p.log_prob(x), a.log_prob(x[..., :3]) + b.log_prob(x[..., 3:]))
    np.testing.assert_allclose(p[1].mean, [0, 0, 0, 1, 1])


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    rows=st.integers(1, 12),
    n=st.integers(1, 40),
    m=st.integers(1, 25),
    zeros=st.floats(0.0, 0.9),
)
def test_the_binary_search_draws_exactly_the_samples_of_the_cdf_count(seed, rows, n, m, zeros):
    rng = np.random.default_rng(seed)
    weights = rng.random((rows, n)) * (rng.random((rows, n)) >= zeros)  # zero weights: ties
    weights[:, -1] += 1e-6
    cdf = np.cumsum(weights / weights.sum(axis=1, keepdims=True), axis=1)
    u = rng.random((rows, m)) * cdf[:, -1:]
    u[0, 0] = cdf[0, rng.integers(n)]  # a draw exactly on a step
    np.testing.assert_array_equal(_count_below(cdf, u), (u[:, :, None] > cdf[:, None, :]).sum(2))
