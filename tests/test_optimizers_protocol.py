"""The optimizer protocol: problems, the loop's budget and checks, batching and its fallback."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handsearch.optimizers import (
    BatchProblem,
    Optimizer,
    Problem,
    make,
    minimize,
    minimize_batch,
)
from handsearch.optimizers.testfunctions import ROSENBROCK, SPHERE


class Counting:
    """An energy that counts the points it scores (and the calls)."""

    def __init__(self, fn=SPHERE):
        self.fn, self.points, self.calls = fn, 0, 0

    def __call__(self, X):
        X = np.asarray(X)
        self.points += int(np.prod(X.shape[:-1]))
        self.calls += 1
        return self.fn(X)


class Greedy(Optimizer):
    """Asks `n` Gaussian points around the first sample at every ask (not batched)."""

    def __init__(self, n: int = 7) -> None:
        self.n = n

    def _setup(self, problem, rng, budget):
        self.centre = problem.initial[0]
        self.told = []

    def _ask(self):
        return self.centre + self.rng_.standard_normal((self.n, self.problem_.dim))

    def _tell(self, X, f):
        self.told.append(len(X))


def sphere_problem(d=3, m=20, seed=0, energy=None, **kw):
    rng = np.random.default_rng(seed)
    return Problem(energy=energy or SPHERE, initial=rng.normal(1.0, 1.0, (m, d)), scale=1.0, **kw)


# --- Problem / BatchProblem validation ------------------------------------------------
def test_problem_converts_and_freezes_arrays():
    p = sphere_problem(lower=-1, upper=[1, 2, 3])
    assert p.dim == 3 and p.scale.shape == (3,) and p.scale.dtype == np.float64
    assert p.lower.tolist() == [-1, -1, -1] and p.upper.tolist() == [1, 2, 3] and p.bounded
    with pytest.raises(ValueError):
        p.initial[0, 0] = 5.0
    assert not sphere_problem().bounded and np.isinf(sphere_problem().upper).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"initial": np.zeros(3)}, r"initial must have shape \(M, d\)"),
        ({"initial": np.zeros((0, 3))}, "initial must have shape"),
        ({"initial": [[0.0, np.nan]]}, "initial has a non-finite value"),
        ({"scale": [1.0, 2.0, 3.0]}, r"scale must have shape"),
        ({"scale": 0.0}, "scale must be finite and > 0"),
        ({"lower": 1.0, "upper": 0.0}, "lower > upper"),
        ({"lower": [np.nan, 0.0]}, "lower contains NaN"),
    ],
)
def test_problem_rejects_bad_arrays_naming_them(kwargs, match):
    args = {"energy": SPHERE, "initial": np.zeros((4, 2)), "scale": 1.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        Problem(**args)


def test_problem_needs_a_callable_energy_and_keywords():
    with pytest.raises(TypeError, match="energy must be callable"):
        Problem(energy=3, initial=np.zeros((2, 2)), scale=1.0)
    with pytest.raises(TypeError):
        Problem(SPHERE, np.zeros((2, 2)), 1.0)  # keywords only


def test_batch_problem_shapes_and_contexts():
    bp = SPHERE.batch_problem(4, 3, np.random.default_rng(0), m=5)
    assert (bp.size, bp.dim) == (4, 3) and bp.scale.shape == (4, 3)
    assert bp.contexts == (None,) * 4
    with pytest.raises(ValueError, match="contexts has 2 entries for 4 problems"):
        BatchProblem(energy=SPHERE, initial=bp.initial, scale=1.0, contexts=[1, 2])
    with pytest.raises(ValueError, match=r"initial must have shape \(B, M, d\)"):
        BatchProblem(energy=SPHERE, initial=np.zeros((5, 3)), scale=1.0)
    with pytest.raises(ValueError, match="scale must have shape"):
        BatchProblem(energy=SPHERE, initial=bp.initial, scale=np.ones((3, 3)))


def test_batch_problem_slices_one_problem_out_of_the_batched_energy():
    bp = ROSENBROCK.batch_problem(3, 4, np.random.default_rng(1), m=6)
    X = np.random.default_rng(2).normal(size=(5, 4))
    for b in range(3):
        p = bp.problem(b)
        np.testing.assert_array_equal(p.initial, bp.initial[b])
        np.testing.assert_allclose(p.energy(X), ROSENBROCK(X))
    with pytest.raises(IndexError):
        bp.problem(3)


# --- budget ---------------------------------------------------------------------------
@pytest.mark.parametrize("budget", [0, -3])
def test_budget_below_one_is_refused(budget):
    with pytest.raises(ValueError, match="budget must be >= 1"):
        minimize("pso", sphere_problem(), budget, rng=0)
    with pytest.raises(ValueError, match="budget must be >= 1"):
        minimize_batch("pso", SPHERE.batch_problem(2, 2, np.random.default_rng(0)), budget, 0)


@pytest.mark.parametrize("budget", [2.5, "10", True, None])
def test_budget_must_be_an_integer(budget):
    with pytest.raises(TypeError, match="budget must be an integer"):
        minimize("naive", sphere_problem(), budget, rng=0)


@pytest.mark.parametrize("budget", [1, 6, 7, 10, 23])
def test_budget_is_never_exceeded_even_when_ask_returns_too_many(budget):
    energy = Counting()
    opt = Greedy(n=7)
    result = minimize(opt, sphere_problem(energy=energy), budget, rng=0)
    assert energy.points == result.evaluations == budget
    assert sum(opt.told) == budget and opt.told[-1] == budget - 7 * (len(opt.told) - 1)
    assert len(result.history) == len(opt.told) == -(-budget // 7)


@given(budget=st.integers(1, 300), n=st.integers(1, 60))
def test_budget_is_spent_exactly_whatever_the_ask_size(budget, n):
    energy = Counting()
    result = minimize(Greedy(n=n), sphere_problem(energy=energy), budget, rng=0)
    assert energy.points == result.evaluations == budget
    assert len(result.history) == -(-budget // n)


def test_clone_needs_options_stored_under_their_names():
    class Forgetful(Greedy):
        def __init__(self, n: int = 3) -> None:
            self.count = n

    with pytest.raises(TypeError, match=r"store each option under its own name \(self.n = n\)"):
        Forgetful().clone()


@pytest.mark.parametrize("name", ["naive", "pso", "random", "pso-pyswarms", "cma", "cma-ref"])
def test_budget_is_spent_exactly_by_optimizers_that_do_not_stop(name):
    energy = Counting()
    result = minimize(name, sphere_problem(m=12, energy=energy), 47, rng=3)
    assert energy.points == result.evaluations
    expected = 12 if name == "naive" else 47
    assert result.evaluations == expected


def test_rng_is_required_and_checked():
    with pytest.raises(TypeError, match="rng"):
        minimize("pso", sphere_problem(), 10, rng=None)
    with pytest.raises(TypeError, match="rng"):
        minimize("pso", sphere_problem(), 10, rng="seed")


# --- what the loop checks -------------------------------------------------------------
def test_nan_energy_is_a_clear_error_naming_energy_optimizer_and_point():
    def broken(X):
        f = SPHERE(X)
        f[2] = np.nan
        return f

    with pytest.raises(
        ValueError, match=r"energy .*broken returned nan for point 2 asked by optimizer 'naive'"
    ):
        minimize("naive", sphere_problem(energy=broken), 10, rng=0)


def test_nan_energy_in_a_batch_names_the_problem():
    def broken(X):
        F = SPHERE(X)
        F[1, 0] = np.inf
        return F

    bp = BatchProblem(energy=broken, initial=np.ones((3, 4, 2)), scale=1.0)
    with pytest.raises(ValueError, match="returned inf for point 0 of problem 1"):
        minimize_batch("pso", bp, 10, rng=0)


def test_energy_of_the_wrong_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"returned shape \(20, 1\).*expected \(20,\)"):
        minimize("naive", sphere_problem(energy=lambda X: SPHERE(X)[:, None]), 30, rng=0)
    bp = BatchProblem(energy=lambda X: SPHERE(X)[0], initial=np.ones((3, 4, 2)), scale=1.0)
    with pytest.raises(ValueError, match=r"expected \(3, 4\)"):
        minimize_batch("naive", bp, 10, rng=0)


class NanAsker(Greedy):
    def _ask(self):
        X = super()._ask()
        X[3, 1] = np.nan
        return X


class FlatAsker(Greedy):
    def _ask(self):
        return np.zeros(self.problem_.dim)


class EmptyAsker(Greedy):
    def _ask(self):
        return np.zeros((0, self.problem_.dim))


def test_asked_points_are_checked_naming_the_optimizer():
    with pytest.raises(ValueError, match=r"optimizer 'NanAsker' asked a non-finite point: row 3"):
        minimize(NanAsker(), sphere_problem(), 20, rng=0)
    with pytest.raises(ValueError, match=r"asked points of shape \(3,\); expected \(P, 3\)"):
        minimize(FlatAsker(), sphere_problem(), 20, rng=0)
    with pytest.raises(ValueError, match="P >= 1"):
        minimize(EmptyAsker(), sphere_problem(), 20, rng=0)


def test_asked_points_are_clipped_into_the_bounds():
    seen = []

    def energy(X):
        seen.append(X.copy())
        return SPHERE(X)

    p = sphere_problem(energy=energy, lower=[-0.5, 0.0, 0.5], upper=[0.5, 1.0, 0.6])
    for name in ["naive", "pso", "random", "cma", "cma-ref", "pso-pyswarms"]:
        seen.clear()
        result = minimize(name, p, 60, rng=0)
        X = np.concatenate(seen)
        assert (X >= p.lower).all() and (X <= p.upper).all(), name
        assert (result.x >= p.lower).all() and (result.x <= p.upper).all()


def test_options_only_with_a_name():
    with pytest.raises(ValueError, match="only accepted with an optimizer name"):
        minimize(make("pso"), sphere_problem(), 10, rng=0, w=0.5)
    with pytest.raises(TypeError, match="registered name or an Optimizer"):
        minimize(42, sphere_problem(), 10, rng=0)


def test_direct_ask_tell_protocol():
    opt = make("pso", swarm_size=5)
    with pytest.raises(RuntimeError, match="call setup"):
        opt.ask()
    p = sphere_problem()
    opt.setup(p, np.random.default_rng(0))
    X = opt.ask()
    assert X.shape == (5, 3)
    with pytest.raises(RuntimeError, match="no point has been told"):
        _ = opt.best
    with pytest.raises(ValueError, match="tell got 6 points but the last ask returned 5"):
        opt.tell(np.zeros((6, 3)), np.zeros(6))
    with pytest.raises(ValueError, match="energy nan told for point 1"):
        opt.tell(X, [1.0, np.nan, 2.0, 3.0, 4.0])
    opt.tell(X[:2], SPHERE(X[:2]))  # a prefix is fine
    x, f = opt.best
    assert f == SPHERE(X[:2]).min() and np.allclose(x, X[np.argmin(SPHERE(X[:2]))])
    with pytest.raises(RuntimeError, match="use the matching ask/tell"):
        opt.ask_batch()
    with pytest.raises(TypeError, match="not batched"):
        make("cma-ref").setup_batch(SPHERE.batch_problem(2, 3, np.random.default_rng(0)), 0)


# --- results --------------------------------------------------------------------------
def test_result_is_an_evaluated_point_with_a_monotone_history():
    energy = Counting(ROSENBROCK)
    p = sphere_problem(d=4, energy=energy)
    for name in ["naive", "pso", "random", "cma", "cma-ref", "pso-pyswarms", "random-fixed"]:
        r = minimize(name, p, 200, rng=5)
        assert r.optimizer == name and r.f == pytest.approx(float(ROSENBROCK(r.x)))
        assert np.all(np.diff(r.history) <= 0) and r.history[-1] == r.f


# --- batches --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["cma-ref", "pso-pyswarms"])
def test_fallback_loop_equals_solving_problems_one_by_one(name):
    bp = ROSENBROCK.batch_problem(3, 4, np.random.default_rng(7), m=10)
    energy = Counting(ROSENBROCK)
    bp = BatchProblem(energy=energy, initial=bp.initial, scale=bp.scale)
    results = minimize_batch(name, bp, 90, rng=11)
    assert energy.calls == len(results[0].history)  # one batched call per round
    streams = np.random.default_rng(11).spawn(3)
    for b, r in enumerate(results):
        alone = minimize(name, bp.problem(b), 90, streams[b])
        np.testing.assert_array_equal(r.x, alone.x)
        np.testing.assert_array_equal(r.history, alone.history)
        assert r.evaluations == alone.evaluations


def test_fallback_pads_problems_that_stopped_or_asked_fewer():
    class Stubborn(Greedy):
        """Stops problem-dependently: after as many tells as its first coordinate."""

        def _is_stopped(self):
            return len(getattr(self, "told", [])) >= int(self.problem_.initial[0, 0])

    initial = np.zeros((3, 2, 2))
    initial[:, 0, 0] = [1, 3, 2]
    energy = Counting()
    bp = BatchProblem(energy=energy, initial=initial, scale=1.0)
    results = minimize_batch(Stubborn(n=4), bp, 100, rng=0)
    assert [r.evaluations for r in results] == [4, 12, 8]
    assert [len(r.history) for r in results] == [1, 3, 2] and energy.calls == 3


@pytest.mark.parametrize("name", ["pso", "cma-ref"])
def test_batch_result_arrays_are_its_results(name):
    """The arrays and the per-problem Results say the same; it indexes like a list."""
    bp = ROSENBROCK.batch_problem(4, 3, np.random.default_rng(2), m=10)
    results = minimize_batch(name, bp, 60, rng=3)
    assert results.x.shape == (4, 3) and results.f.shape == (4,) == results.evaluations.shape
    for b, r in enumerate(results):
        np.testing.assert_array_equal(r.x, results.x[b])
        assert r.f == results.f[b] and r.evaluations == results.evaluations[b]
        assert r.optimizer == name and r.history[-1] == r.f
    assert results[-1].f == results.f[3] and [r.f for r in results[1:3]] == list(results.f[1:3])
    with pytest.raises(IndexError):
        results[4]
    results[0].x[:] = np.nan  # a Result's x is its own copy
    assert np.isfinite(results.x).all()


@pytest.mark.parametrize("name", ["naive", "pso", "random", "cma"])
def test_native_batch_makes_one_energy_call_per_round(name):
    energy = Counting(ROSENBROCK)
    src = ROSENBROCK.batch_problem(50, 5, np.random.default_rng(0), m=30)
    bp = BatchProblem(energy=energy, initial=src.initial, scale=src.scale)
    results = minimize_batch(name, bp, 150, rng=0)
    assert len(results) == 50 and energy.points == sum(r.evaluations for r in results)
    assert energy.calls == len(results[0].history)
    for b, r in enumerate(results):
        assert r.f == pytest.approx(float(ROSENBROCK(r.x)))
        assert r.f <= ROSENBROCK(src.initial[b]).min() + 1e-12


def test_native_batch_of_one_equals_minimize():
    p = sphere_problem(d=5, m=30, seed=4, energy=ROSENBROCK)
    for name in ["pso", "random", "naive", "cma"]:
        alone = minimize(name, p, 300, rng=9)
        [batched] = minimize_batch(name, BatchProblem.from_problems([p]), 300, rng=9)
        np.testing.assert_array_equal(alone.x, batched.x)
        np.testing.assert_array_equal(alone.history, batched.history)


def test_batched_pso_problems_do_not_interact():
    """Problem b's result does not depend on which other problems are in the batch."""
    rng = np.random.default_rng(3)
    bp = SPHERE.batch_problem(4, 3, rng, m=10)
    full = minimize_batch("pso", bp, 100, rng=0)
    assert all(r.f < SPHERE(bp.initial[b]).min() for b, r in enumerate(full))
    # the same problem twice in a batch, with different random streams, both improve
    twin = BatchProblem(energy=SPHERE, initial=np.stack([bp.initial[0]] * 2), scale=1.0)
    a, b = minimize_batch("pso", twin, 100, rng=0)
    assert a.f < SPHERE(bp.initial[0]).min() and b.f < SPHERE(bp.initial[0]).min()
    assert not np.array_equal(a.x, b.x)


def test_package_docstring_example_runs():
    import doctest

    import handsearch.optimizers

    assert doctest.testmod(handsearch.optimizers).failed == 0


@given(
    st.integers(1, 4),
    st.integers(1, 6),
    st.integers(0, 2**32 - 1),
)
def test_the_best_point_is_the_first_lowest_and_survives_equal_later_energies(B, k, seed):
    """The best-so-far bookkeeping matches argmin's first-on-ties, and is strict across rounds."""
    from handsearch.optimizers.protocol import _keep_best

    rng = np.random.default_rng(seed)
    best_x, best_f = np.zeros((B, 2)), np.full(B, np.inf)
    for _ in range(3):
        X = rng.normal(size=(B, k, 2))
        F = rng.integers(0, 3, size=(B, k)).astype(float)  # many ties, within and across rounds
        i = F.argmin(axis=1)
        better = F[np.arange(B), i] < best_f
        want_x = np.where(better[:, None], X[np.arange(B), i], best_x)
        want_f = np.minimum(best_f, F.min(axis=1))
        _keep_best(X, F, best_x, best_f)
        np.testing.assert_array_equal(best_f, want_f)
        np.testing.assert_array_equal(best_x, want_x)
