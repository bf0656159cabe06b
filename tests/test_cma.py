"""The batched CMA-ES (``cma``): step by step against a plain one, and against ``cma-ref``."""

from __future__ import annotations

import numpy as np
import pytest

from handsearch.optimizers import BatchProblem, Problem, make, minimize, minimize_batch
from handsearch.optimizers.cma_es import default_popsize
from handsearch.optimizers.testfunctions import FUNCTIONS, ROSENBROCK, SPHERE


# --- a plain, single-problem CMA-ES to hold the batched one to ------------------------
def plain_cma_es(fn, mean, sigma, C, rng, popsize, generations, diagonal=False):
    """Hansen's tutorial (arXiv:1604.00772), Appendix A, one line per equation, one problem.

    Returns the state after each generation. ``diagonal``: sep-CMA (C kept diagonal,
    c_1 and c_μ times (n + 2) / 3). C^{-1/2} is formed explicitly as B D^{-1} Bᵀ.
    """
    n, lam = len(mean), popsize
    mu = lam // 2
    w = np.array([np.log((lam + 1) / 2) - np.log(i) for i in range(1, mu + 1)])
    w = w / w.sum()
    mueff = 1 / np.sum(w**2)
    cs = (mueff + 2) / (n + mueff + 5)
    ds = 1 + 2 * max(0.0, np.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff)
    if diagonal:
        c1, cmu = c1 * (n + 2) / 3, cmu * (n + 2) / 3
    cmu = min(1 - c1, cmu)
    chin = np.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))
    ps, pc = np.zeros(n), np.zeros(n)
    states = []
    for g in range(generations):
        if diagonal:
            Bm, D = np.eye(n), np.sqrt(np.diag(C))
        else:
            eigenvalues, Bm = np.linalg.eigh(C)
            D = np.sqrt(eigenvalues)
        z = rng.standard_normal((lam, n))
        y = np.array([Bm @ (D * zk) for zk in z])
        x = mean + sigma * y
        f = fn(x)
        best = np.argsort(f, kind="stable")[:mu]
        yw = sum(w[i] * y[best[i]] for i in range(mu))
        mean = mean + sigma * yw
        C_inv_sqrt = Bm @ np.diag(1 / D) @ Bm.T
        ps = (1 - cs) * ps + np.sqrt(cs * (2 - cs) * mueff) * (C_inv_sqrt @ yw)
        sigma = sigma * np.exp(cs / ds * (np.linalg.norm(ps) / chin - 1))
        h = np.linalg.norm(ps) / np.sqrt(1 - (1 - cs) ** (2 * (g + 1))) < (1.4 + 2 / (n + 1)) * chin
        pc = (1 - cc) * pc + h * np.sqrt(cc * (2 - cc) * mueff) * yw
        dh = (1 - h) * cc * (2 - cc)
        rank_mu = sum(w[i] * np.outer(y[best[i]], y[best[i]]) for i in range(mu))
        C = (1 + c1 * dh - c1 - cmu) * C + c1 * np.outer(pc, pc) + cmu * rank_mu
        if diagonal:
            C = np.diag(np.diag(C))
        states.append({"x": x, "mean": mean, "sigma": sigma, "C": C, "ps": ps, "pc": pc, "h": h})
    return states


def batched_states(problem, seed, generations, **options):
    """The batched ``cma`` on one problem, driven by ask/tell; its state after each tell."""
    opt = make("cma", **options)
    opt.setup(problem, seed)
    states = []
    for _ in range(generations):
        X = opt.ask()
        opt.tell(X, problem.energy(X))
        states.append(
            {
                "x": X,
                "mean": opt.mean_[0],
                "sigma": opt.sigma_[0],
                "C": opt.C_[0],
                "ps": opt.p_sigma_[0],
                "pc": opt.p_c_[0],
            }
        )
    return states


CASES = {  # near Rosenbrock's valley (h_σ = 1), and far out on the sphere (h_σ stalls)
    "rosenbrock": (ROSENBROCK, [-1.5, 2.0], [0.3, 0.1], 0.5),
    "far-sphere": (SPHERE, [300.0, -200.0], [1.0, 2.0], 1.0),
}


@pytest.mark.parametrize("diagonal", [False, True])
def test_trajectory_equals_a_plain_single_problem_cma_es(diagonal):
    """d = 2, λ = 6, 12 generations: the same draws give the same means, σ, C, paths."""
    stalls = set()
    for name, (fn, centre, spread, sigma) in CASES.items():
        initial = np.random.default_rng(3).normal(centre, spread, (10, 2))
        problem = Problem(energy=fn, initial=initial, scale=1.0)
        ours = batched_states(problem, 7, 12, popsize=6, sigma=sigma, diagonal=diagonal)
        C0 = np.diag(initial.std(axis=0) ** 2)
        plain = plain_cma_es(
            fn, initial.mean(axis=0), sigma, C0, np.random.default_rng(7), 6, 12, diagonal=diagonal
        )
        for g, (a, b) in enumerate(zip(ours, plain)):
            for key in ["x", "mean", "sigma", "C", "ps", "pc"]:
                np.testing.assert_allclose(
                    a[key],
                    b[key],
                    rtol=1e-10,
                    atol=1e-12 * np.abs(b[key]).max(),
                    err_msg=f"{name}, generation {g}, {key}",
                )
            stalls.add(bool(b["h"]))
        if diagonal:
            assert np.count_nonzero(ours[-1]["C"] - np.diag(np.diag(ours[-1]["C"]))) == 0
    assert stalls == {True, False}  # both branches of h_σ were taken


# --- start, budget, stopping, bounds --------------------------------------------------
def test_starts_from_the_mean_and_spread_of_the_samples():
    rng = np.random.default_rng(0)
    initial = rng.normal(1.0, [0.5, 2.0, 1.0], (40, 3))
    initial[:, 2] = 4.0  # a coordinate that does not spread: the problem's scale
    problem = Problem(energy=SPHERE, initial=initial, scale=[1.0, 1.0, 0.25])
    opt = make("cma", sigma=0.5).setup(problem, 0)
    np.testing.assert_allclose(opt.mean_[0], initial.mean(axis=0))
    spread = np.array([initial[:, 0].std(), initial[:, 1].std(), 0.25])
    np.testing.assert_allclose(opt.C_[0], np.diag(spread**2))
    assert opt.sigma_.tolist() == [0.5] and opt.params_.popsize == default_popsize(3) == 7


def test_a_generation_cut_short_by_the_budget_is_scored_but_not_learnt():
    p = ROSENBROCK.problem(4, np.random.default_rng(1), m=30)  # λ = 8
    opt = make("cma")
    r = minimize(opt, p, 8 * 5 + 3, rng=2)
    assert r.evaluations == 43 and len(r.history) == 6 and opt.generation_ == 5
    assert opt.stopped
    full = make("cma")
    minimize(full, p, 8 * 5, rng=2)
    np.testing.assert_array_equal(opt.mean_, full.mean_)  # the 3 extra points changed nothing
    np.testing.assert_array_equal(opt.C_, full.C_)


def test_the_update_that_spends_the_budget_leaves_the_decomposition_to_a_next_ask():
    p = ROSENBROCK.problem(4, np.random.default_rng(1), m=30)  # λ = 8
    opt = make("cma")
    minimize(opt, p, 8 * 5, rng=2)
    assert opt._stale  # the fifth update spent the budget: C is not decomposed for nothing
    eager = make("cma")
    minimize(eager, p, 8 * 5 + 3, rng=2)  # a sixth, cut generation is asked: decomposed
    assert not eager._stale
    np.testing.assert_array_equal(opt.C_, eager.C_)
    opt.ask()  # asked anyway: the stale factors are brought up to date first
    assert not opt._stale
    B, D = opt.B_[0], opt.D_[0]
    np.testing.assert_allclose(B @ np.diag(D**2) @ B.T, opt.C_[0], atol=1e-12)


def test_converged_problems_freeze_and_the_batch_stops_when_all_have():
    bp = SPHERE.batch_problem(3, 3, np.random.default_rng(0), m=20, shift=2.0)
    opt = make("cma")
    results = minimize_batch(opt, bp, 100_000, rng=0)
    assert opt.done_.all() and all(r.f < 1e-9 for r in results)
    assert results[0].evaluations < 100_000 and len({r.evaluations for r in results}) == 1
    # a frozen problem's distribution no longer changes while the batch goes on
    X = opt.ask_batch()
    before = opt.mean_.copy(), opt.C_.copy(), opt.sigma_.copy()
    opt.tell_batch(X, SPHERE(X))
    for a, b in zip(before, (opt.mean_, opt.C_, opt.sigma_)):
        np.testing.assert_array_equal(a, b)


def test_an_optimum_on_the_bounds_is_found_and_the_mean_stays_inside():
    """Learning from the clipped points: σ shrinks onto the bound instead of running away."""
    p = SPHERE.problem(3, np.random.default_rng(0), m=20, shift=3.0)
    p = Problem(energy=SPHERE, initial=p.initial, scale=1.0, lower=[1.0, -5.0, 2.5], upper=5.0)
    opt = make("cma").setup(p, 0)
    for _ in range(60):
        X = opt.ask()
        assert (X >= p.lower).all() and (X <= p.upper).all()
        opt.tell(X, SPHERE(X))
        assert (opt.mean_ >= p.lower).all() and (opt.mean_ <= p.upper).all()
    assert opt.sigma_[0] < 0.01
    np.testing.assert_allclose(opt.best[0], [1.0, 0.0, 2.5], atol=1e-4)


# --- batches ----------------------------------------------------------------------------
def test_a_problem_result_does_not_depend_on_the_other_problems_in_the_batch():
    """Problem 0 gives the same trajectory whatever problems 1..3 are (same B, same seed).

    As for ``pso``, its result does depend on B (the draws are ``(B, λ, d)``), so a batch
    is not the same as each problem solved alone with spawned seeds.
    """
    a = ROSENBROCK.batch_problem(4, 3, np.random.default_rng(0), m=20)
    b = SPHERE.batch_problem(4, 3, np.random.default_rng(1), m=20, shift=5.0)
    initial = np.concatenate([a.initial[:1], b.initial[1:]])

    def mixed(X):  # problem 0 is Rosenbrock, the others the sphere
        return np.concatenate([ROSENBROCK(X[:1]), SPHERE(X[1:])])

    first = minimize_batch("cma", a, 200, rng=5)[0]
    other = minimize_batch("cma", BatchProblem(energy=mixed, initial=initial, scale=1.0), 200, 5)
    np.testing.assert_array_equal(first.x, other[0].x)
    np.testing.assert_array_equal(first.history, other[0].history)


def test_native_batch_of_one_equals_minimize_with_every_option():
    p = ROSENBROCK.problem(5, np.random.default_rng(4), m=30)
    for options in [{}, {"popsize": 13, "sigma": 0.3}, {"diagonal": True}]:
        alone = minimize("cma", p, 301, rng=9, **options)
        [batched] = minimize_batch("cma", BatchProblem.from_problems([p]), 301, 9, **options)
        np.testing.assert_array_equal(alone.x, batched.x)
        np.testing.assert_array_equal(alone.history, batched.history)


# --- against the cma package ------------------------------------------------------------
@pytest.mark.parametrize("function", sorted(FUNCTIONS))
def test_median_final_energy_within_twice_the_cma_package_over_20_seeds(function):
    """Issue 15's cross-check, in HSO's setting: d = 15 (a finger layer), budget M = 150.

    Twenty problems (each its own proposal samples, N(argmin + 1, 1)) and random streams;
    the batched ``cma`` and ``cma-ref`` (one ``cma.CMAEvolutionStrategy`` per problem)
    spend the same budget.
    """
    fn = FUNCTIONS[function]
    bp = fn.batch_problem(20, 15, np.random.default_rng(0), m=30, shift=1.0)
    ours = np.median([r.f for r in minimize_batch("cma", bp, 150, rng=0)])
    ref = np.median([r.f for r in minimize_batch("cma-ref", bp, 150, rng=0)])
    start = np.median(fn(bp.initial).min(axis=1))
    assert ours < start and ref < start
    assert ours <= 2 * ref, (ours, ref)


# --- options ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"popsize": 1}, r"option popsize must be None or an integer >= 2.*got 1"),
        ({"popsize": 2.5}, "option popsize must be None or an integer >= 2"),
        ({"popsize": True}, "option popsize must be None or an integer >= 2"),
        ({"sigma": 0.0}, "option sigma must be finite and > 0"),
        ({"sigma": float("inf")}, "option sigma must be finite and > 0"),
        ({"sigma": "big"}, "option sigma must be a real number"),
        ({"diagonal": 1}, "option diagonal must be True or False"),
    ],
)
def test_bad_options_name_the_option(options, match):
    with pytest.raises(ValueError, match=match):
        make("cma", **options)
    assert make("cma", popsize=np.int64(9)).popsize == 9


def test_the_threaded_eigendecomposition_is_numpys():
    """The batch of covariance matrices split over threads: NumPy's results, to rounding."""
    from handsearch.optimizers.cma_es import _eigh_batch

    rng = np.random.default_rng(5)
    for d in (2, 15):
        A = rng.normal(size=(40, d, d))
        C = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(d)
        values, vectors = np.empty((40, d)), np.empty((40, d, d))
        _eigh_batch(C, values, vectors)
        expected_values, expected_vectors = np.linalg.eigh(C)
        np.testing.assert_allclose(values, expected_values, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(vectors, expected_vectors, rtol=0, atol=1e-10)
