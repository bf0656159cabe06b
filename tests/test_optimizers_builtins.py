"""Every built-in optimizer: one shared battery, then what each one promises on test functions."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from handsearch.optimizers import BatchProblem, make, minimize, minimize_batch
from handsearch.optimizers.testfunctions import FUNCTIONS, RASTRIGIN, ROSENBROCK, SPHERE

BUILTINS = ["naive", "pso", "pso-pyswarms", "cma", "cma-ref", "random", "random-fixed"]
HAVE_NEVERGRAD = importlib.util.find_spec("nevergrad") is not None
BATTERY = BUILTINS + (["nevergrad:OnePlusOne"] if HAVE_NEVERGRAD else [])
STOCHASTIC = [n for n in BATTERY if n != "naive"]


def rosenbrock_problem(seed=0, d=5, m=30, **kw):
    return ROSENBROCK.problem(d, np.random.default_rng(seed), m=m, **kw)


# --- the shared battery (scikit-learn's check_estimator idea) -------------------------
@pytest.mark.parametrize("name", BATTERY)
def test_same_seed_same_result(name):
    p = rosenbrock_problem(1)
    a, b = minimize(name, p, 120, rng=42), minimize(name, p, 120, np.random.default_rng(42))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.history, b.history)
    assert (a.f, a.evaluations) == (b.f, b.evaluations)


@pytest.mark.parametrize("name", STOCHASTIC)
def test_different_seeds_differ_and_global_numpy_state_is_irrelevant(name):
    p = rosenbrock_problem(1)
    np.random.seed(0)  # noqa: NPY002
    a = minimize(name, p, 120, rng=42)
    np.random.seed(12345)  # noqa: NPY002  (nobody may draw from the legacy global generator)
    b = minimize(name, p, 120, rng=42)
    c = minimize(name, p, 120, rng=43)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


@pytest.mark.parametrize("name", BATTERY)
def test_clone_get_params_and_repr(name):
    opt = make(name)
    twin = make(name, **opt.get_params())
    assert twin.get_params() == opt.get_params() == opt.clone().get_params()
    assert opt.clone().name == name and type(opt).__name__ in repr(opt)
    p = rosenbrock_problem(2)
    np.testing.assert_array_equal(minimize(opt, p, 60, 0).x, minimize(twin, p, 60, 0).x)


@pytest.mark.parametrize("name", BATTERY)
def test_an_instance_can_be_reused_and_keeps_its_state(name):
    opt = make(name)
    p = rosenbrock_problem(3)
    first = minimize(opt, p, 90, rng=5)
    x, f = opt.best
    assert f == first.f and np.array_equal(x, first.x)
    again = minimize(opt, p, 90, rng=5)  # setup starts afresh
    np.testing.assert_array_equal(first.history, again.history)


@pytest.mark.parametrize("name", BATTERY)
def test_improves_on_the_best_initial_sample_at_equal_budget(name):
    """At the budget M of naive sampling: naive keeps the best sample, the others beat it."""
    for seed in range(3):
        p = rosenbrock_problem(seed, m=100)
        best_initial = float(ROSENBROCK(p.initial).min())
        result = minimize(name, p, 100 if name == "naive" else 600, rng=seed)
        if name == "naive":
            assert result.f == best_initial
        else:
            assert result.f < best_initial, (seed, result.f, best_initial)


@pytest.mark.parametrize("name", BATTERY)
@pytest.mark.parametrize("function", sorted(FUNCTIONS))
def test_every_builtin_on_every_test_function(name, function):
    fn = FUNCTIONS[function]
    p = fn.problem(4, np.random.default_rng(0), m=30, shift=0.5, bounded=True)
    result = minimize(name, p, 300, rng=0)
    assert result.evaluations <= 300 and np.isfinite(result.f) and result.f >= fn.f_min
    assert result.f <= float(fn(p.initial).max())
    assert (result.x >= p.lower).all() and (result.x <= p.upper).all()


# --- naive ----------------------------------------------------------------------------
def test_naive_is_the_argmin_of_the_samples_and_stops():
    p = rosenbrock_problem(4, m=50)
    f = ROSENBROCK(p.initial)
    r = minimize("naive", p, 1000, rng=0)
    assert r.evaluations == 50 and len(r.history) == 1
    np.testing.assert_array_equal(r.x, p.initial[np.argmin(f)])
    short = minimize("naive", p, 10, rng=0)  # budget < M: the first `budget` samples
    assert short.evaluations == 10 and short.f == f[:10].min()


# --- pso ------------------------------------------------------------------------------
def test_pso_reaches_the_sphere_minimum():
    p = SPHERE.problem(5, np.random.default_rng(0), m=30, shift=2.0)
    result = minimize("pso", p, 3000, rng=0)
    assert result.f < 1e-3 and result.evaluations == 3000


def test_pso_budget_maps_to_niter_times_swarm_size():
    """Thesis §5.4.3: nIter × S = M. S = 30 and M = 150 give 5 swarm evaluations."""
    p = rosenbrock_problem(0, m=150)
    r = minimize("pso", p, 150, rng=0)
    assert len(r.history) == 5 and r.evaluations == 150
    assert r.history[0] == ROSENBROCK(p.initial[:30]).min()  # the initial swarm, naive on S
    r = minimize("pso", p, 160, rng=0)  # a last partial round of 10 particles
    assert len(r.history) == 6 and r.evaluations == 160
    r = minimize("pso", p, 20, rng=0)  # budget < S: the first 20 samples
    assert r.f == ROSENBROCK(p.initial[:20]).min()


def test_pso_with_fewer_samples_than_swarm_size_uses_them_all():
    opt = make("pso", swarm_size=50)
    opt.setup(rosenbrock_problem(0, m=12), 0)
    assert opt.ask().shape == (12, 5)


def test_pso_clamps_velocity_per_dimension_by_scale():
    rng = np.random.default_rng(0)
    p = SPHERE.problem(3, rng, m=10, shift=50.0, spread=1.0)
    p = type(p)(energy=p.energy, initial=p.initial, scale=[0.1, 1.0, 10.0])
    opt = make("pso", vmax=0.5)
    opt.setup(p, 0)
    X = opt.ask()
    for _ in range(10):
        opt.tell(X, SPHERE(X))
        Y = opt.ask()
        assert (np.abs(Y - X) <= 0.5 * p.scale + 1e-12).all()
        assert np.isclose(np.abs(Y - X)[:, 0].max(), 0.05)  # far from the minimum: clamped
        X = Y


def test_pso_and_pso_pyswarms_follow_the_same_trajectory():
    p = ROSENBROCK.problem(6, np.random.default_rng(5), m=40, shift=1.0, bounded=True)
    for options in [{}, {"w": 0.5, "c1": 2.0, "c2": 1.0, "vmax": 0.3, "swarm_size": 17}]:
        ours = minimize("pso", p, 413, rng=8, **options)
        theirs = minimize("pso-pyswarms", p, 413, rng=8, **options)
        np.testing.assert_array_equal(ours.history, theirs.history)
        np.testing.assert_array_equal(ours.x, theirs.x)


def test_pso_and_pso_pyswarms_agree_statistically_in_batches():
    bp = RASTRIGIN.batch_problem(20, 4, np.random.default_rng(0), m=30, shift=0.5)
    ours = np.array([r.f for r in minimize_batch("pso", bp, 300, rng=1)])
    theirs = np.array([r.f for r in minimize_batch("pso-pyswarms", bp, 300, rng=1)])
    initial = RASTRIGIN(bp.initial[:, :30]).min(axis=1)
    assert (ours < initial).mean() > 0.9 and (theirs < initial).mean() > 0.9
    assert abs(np.median(ours) - np.median(theirs)) < 0.5 * np.median(initial)


def test_pso_is_better_than_naive_at_equal_budget_on_average():
    bp = ROSENBROCK.batch_problem(30, 5, np.random.default_rng(1), m=150, shift=0.5, spread=0.5)
    naive = np.mean([r.f for r in minimize_batch("naive", bp, 150, rng=0)])
    pso = np.mean([r.f for r in minimize_batch("pso", bp, 150, rng=0)])
    assert pso < naive


# --- random ---------------------------------------------------------------------------
def test_random_search_shrinks_its_step_only_when_it_fails():
    p = SPHERE.problem(3, np.random.default_rng(0), m=10)
    opt = make("random", popsize=5, shrink=0.5)
    opt.setup(p, 0)
    X = opt.ask()
    opt.tell(X, SPHERE(X))
    assert opt.sigma_.tolist() == [1.0]
    X = opt.ask()
    opt.tell(X, np.full(5, 1e9))  # no improvement
    assert opt.sigma_.tolist() == [0.5]
    X = opt.ask()
    opt.tell(X, np.zeros(5))  # improvement
    assert opt.sigma_.tolist() == [0.5]
    fixed = make("random-fixed")
    assert fixed.shrink == 1.0 and type(fixed) is type(opt)


# --- cma (the batched one has its own file, test_cma.py) -------------------------------
def test_cma_ref_starts_from_the_mean_and_spread_of_the_samples():
    p = rosenbrock_problem(0, m=200)
    opt = make("cma-ref", sigma=0.5)
    opt.setup(p, 0)
    np.testing.assert_allclose(opt.es_.mean, p.initial.mean(axis=0))
    np.testing.assert_allclose(opt.es_.stds, 0.5 * p.initial.std(axis=0), rtol=1e-4)


@pytest.mark.parametrize("name", ["cma", "cma-ref"])
def test_cma_converges_on_the_sphere_and_stops_by_itself(name):
    p = SPHERE.problem(4, np.random.default_rng(0), m=20, shift=2.0)
    r = minimize(name, p, 5000, rng=0)
    assert r.f < 1e-8 and r.evaluations < 5000


# --- nevergrad ------------------------------------------------------------------------
@pytest.mark.skipif(not HAVE_NEVERGRAD, reason="nevergrad (extra 'nevergrad') not installed")
def test_nevergrad_bridge_runs_any_nevergrad_optimizer():
    p = SPHERE.problem(3, np.random.default_rng(0), m=20, shift=2.0)
    for name in ["nevergrad:CMA", "nevergrad:DE"]:
        r = minimize(name, p, 200, rng=0)
        assert r.optimizer == name and r.f < SPHERE(p.initial).min() and r.evaluations == 200
    r = minimize("nevergrad:OnePlusOne", p, 50, rng=0, num_workers=4)
    assert r.evaluations == 50 and len(r.history) == 13
    with pytest.raises(ValueError, match=r"nevergrad has no optimizer 'CMAA'.*did you mean"):
        make("nevergrad:CMAA")
    with pytest.raises(ValueError, match="has no option 'bogus'; its options are: num_workers"):
        make("nevergrad:CMA", bogus=1)
    # NGOpt (the default) in the HSO layer setting: d = 15, budget M = 150
    layer = SPHERE.problem(15, np.random.default_rng(0), m=30)
    ngopt = minimize("nevergrad:NGOpt", layer, 150, rng=0)
    assert ngopt.evaluations == 150 and ngopt.f < SPHERE(layer.initial).min()


def test_nevergrad_missing_gives_the_install_hint(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "nevergrad", None)  # import now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'handsearch\[nevergrad\]'"):
        make("nevergrad:NGOpt")
    from handsearch.optimizers import describe

    [family] = [i for i in describe() if i.name == "nevergrad:<Name>"]
    assert "not installed" in family.description


def test_batch_problem_helpers_accept_every_builtin():
    bp = BatchProblem.from_problems([rosenbrock_problem(s, d=3, m=10) for s in range(3)])
    for name in BATTERY:
        results = minimize_batch(name, bp, 40, rng=0)
        assert [r.optimizer for r in results] == [name] * 3
        assert all(r.evaluations <= 40 for r in results)
