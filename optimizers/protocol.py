"""The optimizer protocol: what an optimizer sees (Problem), speaks (ask/tell) and returns (Result).

One partial pose search is a :class:`Problem`: a batched energy ``(P, d) -> (P,)``, the
proposal's samples ``initial (M, d)``, a per-dimension ``scale`` and optional bounds.
The HSO pipeline solves many independent problems of the same dimension at once (one
per hierarchy chain) against one batched energy; that is a :class:`BatchProblem`.

An :class:`Optimizer` speaks ask/tell, as Nevergrad and ``cma`` do. The loop that
spends the budget lives in one place, :func:`handsearch.optimizers.minimize`; an
algorithm implements four hooks and nothing else:

``_setup(problem, rng, budget)``
    start a fresh search (the budget is given for planning and may be ``None``);
``_ask() -> (P, d)``
    the next points to evaluate;
``_tell(X, f)``
    the energies of the points just asked. ``X`` is a *prefix* of the last ask (fewer
    rows when the budget ran out) and holds the points as evaluated (clipped to the
    bounds); an optimizer must accept that;
``_is_stopped() -> bool``
    optional: True once the optimizer has nothing more to ask (naive sampling after its
    one round, CMA-ES after a termination criterion).

The public :meth:`Optimizer.ask`, :meth:`Optimizer.tell` and :attr:`Optimizer.best`
wrap the hooks: they validate shapes and finiteness with messages that name the
optimizer, clip asked points into the bounds and keep track of the best point told.

A *batched* optimizer (class attribute ``batched = True``, Nevergrad-style capability
flag) instead implements ``_setup_batch``, ``_ask_batch -> (B, P, d)`` and
``_tell_batch(X (B, k, d), F (B, k))`` for B independent problems at once, vectorised;
it stops all its problems together. It still speaks the single-problem protocol (as a
batch of one). An optimizer without the flag is run on a batch by
:func:`~handsearch.optimizers.minimize_batch` as one clone per problem, in lockstep, so
a plugin author writes only the simple version.

Options are keyword arguments of ``__init__``, stored under the same names (so that
:meth:`Optimizer.get_params` and :meth:`Optimizer.clone` work, as in scikit-learn).
Unlike scikit-learn, ``__init__`` also checks their values: a bad option then fails at
``make(...)``, where it was written, rather than in the middle of a run.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numba
import numpy as np

from handsearch.optimizers._validation import (
    all_finite,
    as_energies,
    as_generator,
    callable_name,
    check_budget,
    first_bad,
)

__all__ = ["BatchProblem", "Optimizer", "Problem", "Result"]

Energy = Callable[[np.ndarray], np.ndarray]


# --- arrays ---------------------------------------------------------------------------
def _float_array(value: Any, name: str, owner: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{owner}: {name} must be an array of numbers ({exc})") from None
    return arr


def _per_dimension(
    value: Any, name: str, owner: str, lead: tuple[int, ...], d: int, *, fill: float | None
) -> np.ndarray:
    """``value`` broadcast to ``lead + (d,)``: a scalar, ``(d,)`` or the full shape."""
    if value is None:
        return np.full(lead + (d,), fill)
    arr = _float_array(value, name, owner)
    allowed = [(), (d,), lead + (d,)]
    if arr.shape not in allowed:
        expected = " or ".join(str(s) for s in dict.fromkeys(allowed))
        raise ValueError(f"{owner}: {name} must have shape {expected}, got {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"{owner}: {name} contains NaN")
    return np.broadcast_to(arr, lead + (d,)).copy()


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _check_space(
    initial: Any, scale: Any, lower: Any, upper: Any, owner: str, ndim: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate and convert the arrays shared by Problem and BatchProblem."""
    init = _float_array(initial, "initial", owner)
    shape = "(M, d)" if ndim == 2 else "(B, M, d)"
    if init.ndim != ndim or min(init.shape, default=0) < 1:
        raise ValueError(
            f"{owner}: initial must have shape {shape} with every size >= 1 "
            f"(the proposal's samples), got shape {init.shape}"
        )
    if not np.isfinite(init).all():
        raise ValueError(
            f"{owner}: initial has a non-finite value at {first_bad(~np.isfinite(init))}"
        )
    lead, d = init.shape[:-2], init.shape[-1]
    sc = _per_dimension(scale, "scale", owner, lead, d, fill=None)
    if not (np.isfinite(sc) & (sc > 0)).all():
        raise ValueError(f"{owner}: scale must be finite and > 0 in every dimension, got {scale!r}")
    lo = _per_dimension(lower, "lower", owner, lead, d, fill=-np.inf)
    hi = _per_dimension(upper, "upper", owner, lead, d, fill=np.inf)
    if (lo > hi).any():
        raise ValueError(f"{owner}: lower > upper at {first_bad(lo > hi)}")
    return init, sc, lo, hi


# --- problems -------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class Problem:
    """One search: minimise ``energy`` over R^d, starting from the proposal's samples.

    ``energy(X (P, d)) -> (P,)`` scores P points in one call (energies are batched);
    ``initial (M, d)`` are samples from the proposal (naive sampling evaluates them,
    PSO starts its swarm from them, CMA-ES takes their mean and spread); ``scale`` is the
    per-dimension size of a meaningful step (a scalar or ``(d,)``, e.g. 10 mm), used for
    velocity clamps and step sizes; ``lower``/``upper`` are optional bounds (scalar or
    ``(d,)``; asked points are clipped into them); ``context`` is whatever a policy-based
    optimizer observes (depth crop, partial pose, layer) and is opaque to the others.

    Arrays are copied to float64 and made read-only, so no optimizer can change them.
    """

    energy: Energy
    initial: np.ndarray
    scale: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    context: Any = None

    def __post_init__(self) -> None:
        if not callable(self.energy):
            raise TypeError(f"Problem: energy must be callable, got {type(self.energy).__name__}")
        arrays = _check_space(self.initial, self.scale, self.lower, self.upper, "Problem", 2)
        for name, arr in zip(("initial", "scale", "lower", "upper"), arrays):
            object.__setattr__(self, name, _frozen(arr))

    @property
    def dim(self) -> int:
        """d, the number of coordinates searched."""
        return int(self.initial.shape[1])

    @property
    def bounded(self) -> bool:
        """Whether any bound is finite."""
        return bool(np.isfinite(self.lower).any() or np.isfinite(self.upper).any())

    def __repr__(self) -> str:
        return (
            f"Problem(d={self.dim}, M={self.initial.shape[0]}, bounded={self.bounded}, "
            f"energy={callable_name(self.energy)})"
        )


class _StackedEnergy:
    """A batched energy ``(B, P, d) -> (B, P)`` made of B single-problem energies."""

    def __init__(self, energies: Sequence[Energy]) -> None:
        self.energies = list(energies)
        names = dict.fromkeys(callable_name(e) for e in self.energies)
        self.label = next(iter(names)) if len(names) == 1 else "[" + ", ".join(names) + "]"

    def __call__(self, X: np.ndarray) -> np.ndarray:
        rows = []
        for b, energy in enumerate(self.energies):
            f = as_energies(energy(X[b]), energy)
            if f.shape != (X.shape[1],):
                raise ValueError(
                    f"energy {callable_name(energy)} returned shape {f.shape} for points of shape "
                    f"{X[b].shape}; expected ({X.shape[1]},), one energy per point"
                )
            rows.append(f)
        return rows[0][None] if len(rows) == 1 else np.stack(rows)


class _SlicedEnergy:
    """Problem b's energy ``(P, d) -> (P,)`` cut out of a batched energy.

    The other problems' rows are filled with their first initial sample, so one call
    costs as much as a full batched call: this is for checking and debugging (solve one
    chain alone), not for speed.
    """

    def __init__(self, batch: BatchProblem, index: int) -> None:
        self.batch, self.index = batch, index
        self.label = f"{callable_name(batch.energy)}[problem {index}]"

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        full = np.repeat(self.batch.initial[:, :1], X.shape[0], axis=1)
        full[self.index] = X
        return as_energies(self.batch.energy(full), self.batch.energy)[self.index]


@dataclass(frozen=True, kw_only=True, eq=False, repr=False)
class BatchProblem:
    """B independent problems of the same dimension d, scored by one batched energy.

    ``energy(X (B, P, d)) -> (B, P)`` scores P points of every problem in one call (the
    HSO pipeline: one problem per hierarchy chain, all chains' points in one call);
    rows of different problems must not influence each other. ``initial (B, M, d)``;
    ``scale``, ``lower``, ``upper`` are scalars, ``(d,)`` or ``(B, d)``; ``contexts`` is
    None or a sequence of B contexts.
    """

    energy: Callable[[np.ndarray], np.ndarray]
    initial: np.ndarray
    scale: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    contexts: Sequence[Any] | None = None

    def __post_init__(self) -> None:
        if not callable(self.energy):
            raise TypeError(
                f"BatchProblem: energy must be callable, got {type(self.energy).__name__}"
            )
        arrays = _check_space(self.initial, self.scale, self.lower, self.upper, "BatchProblem", 3)
        for name, arr in zip(("initial", "scale", "lower", "upper"), arrays):
            object.__setattr__(self, name, _frozen(arr))
        if self.contexts is None:
            object.__setattr__(self, "contexts", (None,) * self.size)
        else:
            contexts = tuple(self.contexts)
            if len(contexts) != self.size:
                raise ValueError(
                    f"BatchProblem: contexts has {len(contexts)} entries for {self.size} problems"
                )
            object.__setattr__(self, "contexts", contexts)

    @property
    def size(self) -> int:
        """B, the number of problems."""
        return int(self.initial.shape[0])

    @property
    def dim(self) -> int:
        """d, the number of coordinates searched in every problem."""
        return int(self.initial.shape[2])

    def problem(self, index: int) -> Problem:
        """Problem ``index`` on its own (its energy costs one full batched call; see above)."""
        if not -self.size <= index < self.size:
            raise IndexError(f"BatchProblem: problem {index} out of range for {self.size}")
        b = index % self.size
        return Problem(
            energy=_SlicedEnergy(self, b),
            initial=self.initial[b],
            scale=self.scale[b],
            lower=self.lower[b],
            upper=self.upper[b],
            context=self.contexts[b],
        )

    @classmethod
    def from_problems(cls, problems: Sequence[Problem]) -> BatchProblem:
        """Stack problems of the same d and M; the energy calls each problem's own in turn.

        Convenient (and what :func:`~handsearch.optimizers.minimize` uses for a single
        problem), but B energy calls per round: write a batched energy for speed.
        """
        problems = list(problems)
        if not problems or not all(isinstance(p, Problem) for p in problems):
            raise TypeError("BatchProblem.from_problems: expected a non-empty list of Problem")
        shapes = {p.initial.shape for p in problems}
        if len(shapes) != 1:
            raise ValueError(
                f"BatchProblem.from_problems: every problem needs the same initial shape (M, d), "
                f"got {sorted(shapes)}"
            )
        return cls(
            energy=_StackedEnergy([p.energy for p in problems]),
            initial=np.stack([p.initial for p in problems]),
            scale=np.stack([p.scale for p in problems]),
            lower=np.stack([p.lower for p in problems]),
            upper=np.stack([p.upper for p in problems]),
            contexts=[p.context for p in problems],
        )

    def __repr__(self) -> str:
        B, M, d = self.initial.shape
        return f"BatchProblem(B={B}, d={d}, M={M}, energy={callable_name(self.energy)})"


# --- result ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Result:
    """The outcome of one search.

    ``x (d,)`` is the best point evaluated and ``f`` its energy (always a point that
    was actually scored, never a model's guess); ``evaluations`` how many energy
    evaluations were spent (<= budget; fewer when the optimizer stopped on its own);
    ``history`` the best energy after each tell; ``optimizer`` its registered name.
    """

    x: np.ndarray
    f: float
    evaluations: int
    history: np.ndarray = field(repr=False)
    optimizer: str = ""

    def __repr__(self) -> str:
        return (
            f"Result(optimizer={self.optimizer!r}, f={self.f:.6g}, "
            f"evaluations={self.evaluations}, tells={len(self.history)})"
        )


class BatchResult(Sequence[Result]):
    """The outcomes of B searches, as arrays and as a sequence of :class:`Result`.

    ``x (B, d)``, ``f (B,)`` and ``evaluations (B,)`` hold every problem's outcome at
    once (what a caller of many small searches, such as HSO, reads); indexing or
    iterating gives each problem's :class:`Result`, built when asked for, so
    ``[r.f for r in minimize_batch(...)]`` reads as it did when a list was returned.
    """

    def __init__(
        self,
        x: np.ndarray,
        f: np.ndarray,
        evaluations: np.ndarray,
        told: np.ndarray,
        bests: np.ndarray,
        optimizer: str,
    ) -> None:
        self.x, self.f, self.evaluations, self.optimizer = x, f, evaluations, optimizer
        self._told, self._bests = told, bests  # (rounds, B): told or not, best energy after

    def __len__(self) -> int:
        return len(self.f)

    def __getitem__(self, index: int | slice) -> Any:
        if isinstance(index, slice):
            return [self[b] for b in range(len(self))[index]]
        b = range(len(self))[index]  # an IndexError names a bad index as a list would
        return Result(
            x=self.x[b].copy(),
            f=float(self.f[b]),
            evaluations=int(self.evaluations[b]),
            history=self._bests[self._told[:, b], b],
            optimizer=self.optimizer,
        )

    def __repr__(self) -> str:
        return f"BatchResult(optimizer={self.optimizer!r}, B={len(self)})"


@numba.njit(cache=True)
def _keep_best(X, F, best_x, best_f):
    """Each problem's best point so far, in place: ``X (B, k, d)``, ``F (B, k)`` finite.

    The first of equal energies wins within a round, and an earlier point wins over a
    later one of the same energy (strictly lower replaces), as ``argmin`` would do.
    """
    for b in range(F.shape[0]):
        j = 0
        for i in range(1, F.shape[1]):
            if F[b, i] < F[b, j]:
                j = i
        if F[b, j] < best_f[b]:
            best_f[b] = F[b, j]
            for k in range(X.shape[2]):
                best_x[b, k] = X[b, j, k]


# --- optimizer ------------------------------------------------------------------------
class Optimizer:
    """Base class of every optimizer; see the module docstring for the hooks to write.

    Attributes set by :meth:`setup` end with an underscore (``problem_``, ``rng_``,
    ``budget_``), as in scikit-learn; ``name`` is the registered name :func:`make`
    used (the class name when built directly).
    """

    batched: ClassVar[bool] = False
    """Capability flag: True when the ``_*_batch`` hooks solve B problems at once."""

    name: str | None = None

    # -- options (scikit-learn style) --------------------------------------------------
    @classmethod
    def option_names(cls) -> list[str]:
        """The keyword options of ``__init__``, in order."""
        params = inspect.signature(cls.__init__).parameters.values()
        return [
            p.name
            for p in params
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]

    def get_params(self) -> dict[str, Any]:
        """The options this instance was built with."""
        try:
            return {k: getattr(self, k) for k in self.option_names()}
        except AttributeError as exc:
            raise TypeError(
                f"{type(self).__name__}: __init__ must store each option under its own name "
                f"(self.{exc.name} = {exc.name}) so that the optimizer can be cloned"
            ) from None

    def clone(self) -> Optimizer:
        """A fresh, unfitted instance with the same options and name."""
        new = type(self)(**self.get_params())
        new.name = self.name
        return new

    def initial_needed(self, budget: int) -> int | None:
        """How many of a problem's ``initial`` samples this optimizer reads, at most.

        A caller that draws the samples (HSO) draws no more than this; None (the
        default) means it may read all ``budget`` of them, as naive sampling does.
        """
        return None

    @property
    def label(self) -> str:
        """The name used in messages: the registered name, else the class name."""
        return self.name or type(self).__name__

    def __repr__(self) -> str:
        options = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        name = f"  # {self.name}" if self.name else ""
        return f"{type(self).__name__}({options}){name}"

    # -- single-problem protocol -------------------------------------------------------
    def setup(
        self, problem: Problem, rng: np.random.Generator | int, budget: int | None = None
    ) -> Optimizer:
        """Start a fresh search on ``problem``, drawing every random number from ``rng``."""
        if not isinstance(problem, Problem):
            raise TypeError(f"{self.label}: setup expects a Problem, got {type(problem).__name__}")
        self._start(rng, budget, BatchProblem.from_problems([problem]), single=True)
        self.problem_ = problem
        if self.batched:
            self._setup_batch(self.batch_, self.rng_, budget)
        else:
            self._setup(problem, self.rng_, budget)
        return self

    def ask(self) -> np.ndarray:
        """The next points to evaluate, ``(P, d)``, finite and clipped into the bounds."""
        self._require(single=True)
        if self.batched:
            return self._checked_ask(self._ask_batch(), has_batch_axis=True)[0]
        return self._checked_ask(self._ask(), has_batch_axis=False)[0]

    def tell(self, X: Any, f: Any) -> None:
        """Report the energies ``f (k,)`` of the points ``X (k, d)``, a prefix of the last ask."""
        self._require(single=True)
        X, f = self._numbers(X, "X", "points"), self._numbers(f, "f", "energies")
        self._accept(*self._checked_tell(X[None], f[None]))

    @property
    def best(self) -> tuple[np.ndarray, float]:
        """``(x, f)``: the best point told so far and its energy."""
        self._require(single=True)
        if not np.isfinite(self._best_f[0]):
            raise RuntimeError(f"{self.label}: no point has been told yet")
        return self._best_x[0].copy(), float(self._best_f[0])

    @property
    def stopped(self) -> bool:
        """True once the optimizer has nothing more to ask."""
        return bool(self._is_stopped())

    # -- batched protocol (batched optimizers only) ------------------------------------
    def setup_batch(
        self, batch: BatchProblem, rng: np.random.Generator | int, budget: int | None = None
    ) -> Optimizer:
        """Start a fresh search on every problem of ``batch`` (``budget`` per problem)."""
        if not self.batched:
            raise TypeError(
                f"optimizer {self.label!r} is not batched (batched = False); "
                "minimize_batch runs one clone of it per problem"
            )
        if not isinstance(batch, BatchProblem):
            raise TypeError(
                f"{self.label}: setup_batch expects a BatchProblem, got {type(batch).__name__}"
            )
        self._start(rng, budget, batch, single=False)
        self._setup_batch(batch, self.rng_, budget)
        return self

    def ask_batch(self) -> np.ndarray:
        """The next points of every problem, ``(B, P, d)``."""
        self._require(single=False)
        return self._checked_ask(self._ask_batch(), has_batch_axis=True)

    def tell_batch(self, X: Any, F: Any) -> None:
        """Report energies ``F (B, k)`` of ``X (B, k, d)``, a prefix of the last ask per problem."""
        self._require(single=False)
        X, F = self._numbers(X, "X", "points"), self._numbers(F, "F", "energies")
        self._accept(*self._checked_tell(X, F))

    @property
    def best_batch(self) -> tuple[np.ndarray, np.ndarray]:
        """``(X (B, d), f (B,))``: each problem's best point told so far (f = inf if none)."""
        self._require(single=False)
        return self._best_x.copy(), self._best_f.copy()

    # -- hooks -------------------------------------------------------------------------
    def _setup(self, problem: Problem, rng: np.random.Generator, budget: int | None) -> None:
        raise NotImplementedError(f"{type(self).__name__} must implement _setup (or be batched)")

    def _ask(self) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} must implement _ask (or be batched)")

    def _tell(self, X: np.ndarray, f: np.ndarray) -> None:
        raise NotImplementedError(f"{type(self).__name__} must implement _tell (or be batched)")

    def _setup_batch(
        self, batch: BatchProblem, rng: np.random.Generator, budget: int | None
    ) -> None:
        raise NotImplementedError(f"{type(self).__name__} is batched but lacks _setup_batch")

    def _ask_batch(self) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} is batched but lacks _ask_batch")

    def _tell_batch(self, X: np.ndarray, F: np.ndarray) -> None:
        raise NotImplementedError(f"{type(self).__name__} is batched but lacks _tell_batch")

    def _is_stopped(self) -> bool:
        return False

    # -- machinery ---------------------------------------------------------------------
    def _start(self, rng: Any, budget: int | None, batch: BatchProblem, single: bool) -> None:
        self.rng_ = as_generator(rng, owner=f"{self.label}: ")
        if budget is not None:
            check_budget(budget)
        self.budget_ = budget
        self.batch_ = batch
        self._single = single
        self._asked = 0
        self._best_x = np.array(batch.initial[:, 0])
        self._best_f = np.full(batch.size, np.inf)
        self._bounded = bool(np.isfinite(batch.lower).any() or np.isfinite(batch.upper).any())

    def _numbers(self, value: Any, name: str, what: str) -> np.ndarray:
        """A told array as float64; anything that is not numbers names the argument."""
        try:
            return np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.label}: tell got {name} that are not {what} ({exc})") from None

    def _require(self, *, single: bool) -> None:
        if not hasattr(self, "_single"):
            raise RuntimeError(f"{self.label}: call setup(problem, rng) before ask/tell")
        if self._single != single:
            what = "setup(problem, ...)" if self._single else "setup_batch(batch, ...)"
            raise RuntimeError(
                f"{self.label}: was started with {what}; use the matching ask/tell methods"
            )

    def _checked_ask(self, X: Any, *, has_batch_axis: bool) -> np.ndarray:
        """``X`` as ``(B, P, d)`` float64, validated and clipped into the bounds."""
        B, d = self.batch_.size, self.batch_.dim
        try:
            X = np.array(X, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"optimizer {self.label!r} asked something not an array: {exc}"
            ) from None
        ndim = 3 if has_batch_axis else 2
        lead = (B,) if has_batch_axis else ()
        if X.ndim != ndim or X.shape[:-2] != lead or X.shape[-1] != d or X.shape[-2] < 1:
            expected = f"({B}, P, {d})" if has_batch_axis else f"(P, {d})"
            raise ValueError(
                f"optimizer {self.label!r} asked points of shape {X.shape}; expected {expected} "
                "with P >= 1 (an optimizer with nothing more to ask sets stopped instead)"
            )
        if not has_batch_axis:
            X = X[None]
        if not all_finite(X):
            b, i, _ = first_bad(~np.isfinite(X))
            problem = "" if self._single else f" of problem {b}"
            raise ValueError(
                f"optimizer {self.label!r} asked a non-finite point: row {i}{problem} is {X[b, i]}"
            )
        if self._bounded:
            np.maximum(X, self.batch_.lower[:, None, :], out=X)
            np.minimum(X, self.batch_.upper[:, None, :], out=X)
        self._asked = X.shape[1]
        return X

    def _checked_tell(self, X: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        B, d = self.batch_.size, self.batch_.dim
        k = F.shape[1] if F.ndim == 2 else -1
        if X.ndim != 3 or X.shape[0] != B or X.shape[2] != d or F.shape != (B, X.shape[1]) or k < 1:
            shapes = (X.shape[1:], F.shape[1:]) if self._single else (X.shape, F.shape)
            raise ValueError(
                f"{self.label}: tell got points of shape {shapes[0]} and energies of shape "
                f"{shapes[1]}; expected matching (k, d) and (k,) with d = {d}, k >= 1"
            )
        if k > self._asked:
            raise ValueError(
                f"{self.label}: tell got {k} points but the last ask returned {self._asked} "
                "(tell the asked points, or a prefix of them)"
            )
        if not all_finite(F):
            b, i = first_bad(~np.isfinite(F))
            problem = "" if self._single else f" of problem {b}"
            raise ValueError(f"{self.label}: energy {F[b, i]} told for point {i}{problem}")
        return X, F

    def _accept(self, X: np.ndarray, F: np.ndarray) -> None:
        """Record checked energies ``F (B, k)`` of ``X (B, k, d)``: the best, then the hook.

        The loop calls this directly, having checked the energies itself.
        """
        _keep_best(X, F, self._best_x, self._best_f)
        self._asked = 0
        if self.batched:
            self._tell_batch(X, F)
        else:
            self._tell(X[0], F[0])
