"""The search loop: spend a budget of energy evaluations through ask/tell (the one loop there is).

:func:`minimize` solves one :class:`Problem`, :func:`minimize_batch` B independent
problems against one batched energy. Both run :func:`_run`, which

- never exceeds the budget: an ask larger than what is left is truncated, and the
  optimizer is told the prefix that was evaluated;
- stops early when the optimizer says it has nothing more to ask (``stopped``);
- evaluates every problem's points in ONE energy call per round;
- checks at the boundary that the energy returned one finite value per point, naming
  the energy, the optimizer, the problem and the point when it did not (asked points
  are checked, and clipped into the bounds, by :meth:`Optimizer.ask`).

A batched optimizer (``batched = True``) runs as one instance on the whole batch. Any
other runs as one :meth:`~Optimizer.clone` per problem, in lockstep: each round every
clone asks, the points are stacked (rows of a clone that asked fewer points, or has
finished, are padded with its problem's first initial sample, evaluated and thrown
away) and scored in one call. Clone ``b`` draws from ``rng.spawn(B)[b]``, so the
result for problem ``b`` equals ``minimize(optimizer, batch.problem(b), budget,
rng.spawn(B)[b])``, solved alone.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from handsearch.optimizers._validation import (
    all_finite,
    as_energies,
    as_generator,
    callable_name,
    check_budget,
    first_bad,
)
from handsearch.optimizers.protocol import (
    BatchProblem,
    BatchResult,
    Optimizer,
    Problem,
    Result,
)
from handsearch.optimizers.registry import make

__all__ = ["minimize", "minimize_batch"]


def _resolve(optimizer: str | Optimizer, options: dict[str, Any]) -> Optimizer:
    if isinstance(optimizer, str):
        return make(optimizer, **options)
    if isinstance(optimizer, Optimizer):
        if options:
            raise ValueError(
                f"options {sorted(options)} are only accepted with an optimizer name; "
                f"{optimizer.label!r} is already built"
            )
        return optimizer
    raise TypeError(
        f"optimizer must be a registered name or an Optimizer, got {type(optimizer).__name__}"
    )


def minimize(
    optimizer: str | Optimizer,
    problem: Problem,
    budget: int,
    rng: np.random.Generator | int,
    **options: Any,
) -> Result:
    """Minimise ``problem.energy`` with at most ``budget`` energy evaluations.

    ``optimizer`` is a registered name (built with ``options``) or an instance (which is
    set up afresh and used; read its state afterwards). Same seed, same Result.
    """
    opt = _resolve(optimizer, options)
    budget = check_budget(budget)
    if not isinstance(problem, Problem):
        raise TypeError(f"minimize expects a Problem, got {type(problem).__name__}")
    opt.setup(problem, as_generator(rng), budget)
    return _run(_Lockstep([opt]), opt.batch_, budget, single=True)[0]


def minimize_batch(
    optimizer: str | Optimizer,
    batch: BatchProblem,
    budget: int,
    rng: np.random.Generator | int,
    **options: Any,
) -> BatchResult:
    """Minimise each of B independent problems with at most ``budget`` evaluations *each*.

    A batched optimizer solves all at once (vectorised); any other is cloned per problem
    (see the module docstring for the random streams). Returns a :class:`BatchResult`:
    the outcomes as arrays (``x``, ``f``, ``evaluations``), and one Result per problem
    when indexed or iterated.
    """
    opt = _resolve(optimizer, options)
    budget = check_budget(budget)
    if not isinstance(batch, BatchProblem):
        raise TypeError(f"minimize_batch expects a BatchProblem, got {type(batch).__name__}")
    rng = as_generator(rng)
    if opt.batched:
        opt.setup_batch(batch, rng, budget)
        return _run(_Native(opt), batch, budget, single=False)
    streams = rng.spawn(batch.size)
    clones = [opt.clone().setup(batch.problem(b), streams[b], budget) for b in range(batch.size)]
    return _run(_Lockstep(clones), batch, budget, single=False)


# --- drivers: one optimizer on the batch, or one clone per problem --------------------
class _Native:
    """A batched optimizer: one ask and one tell per round for all problems."""

    def __init__(self, opt: Optimizer) -> None:
        self.opt = opt
        self.label = opt.label

    def stopped(self) -> bool | np.ndarray:
        return self.opt.stopped

    def ask(self, active: np.ndarray, remaining: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = self.opt.ask_batch()
        return X, np.where(active, np.minimum(X.shape[1], remaining), 0)

    def tell(self, X: np.ndarray, F: np.ndarray, counts: np.ndarray, k: int) -> None:
        self.opt._accept(X, F)  # k rows for every problem: they advance together

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        return self.opt._best_x, self.opt._best_f


class _Lockstep:
    """One single-problem optimizer per problem, asked and told in lockstep."""

    def __init__(self, opts: list[Optimizer]) -> None:
        self.opts = opts
        self.label = opts[0].label

    def stopped(self) -> bool | np.ndarray:
        if len(self.opts) == 1:
            return self.opts[0].stopped
        return np.array([o.stopped for o in self.opts])

    def ask(self, active: np.ndarray, remaining: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        B = len(self.opts)
        if B == 1:  # minimize: no stacking, no padding
            X = self.opts[0].ask()
            return X[None], np.minimum(len(X), remaining)
        which = np.flatnonzero(active).tolist()
        asked = [self.opts[b].ask() for b in which]
        counts = np.zeros(B, dtype=np.int64)
        counts[which] = [len(Xb) for Xb in asked]
        np.minimum(counts, remaining, out=counts)
        if len(which) == B and len({len(Xb) for Xb in asked}) == 1:
            return np.stack(asked), counts  # the common case: one array, no padding
        X = np.zeros((B, int(counts.max()), self.opts[0].batch_.dim))
        for b, Xb in zip(which, asked):
            X[b, : counts[b]] = Xb[: counts[b]]
        return X, counts

    def tell(self, X: np.ndarray, F: np.ndarray, counts: np.ndarray, k: int) -> None:
        if len(self.opts) == 1:
            self.opts[0]._accept(X, F)
            return
        for b in np.flatnonzero(counts).tolist():
            n = int(counts[b])
            self.opts[b]._accept(X[b : b + 1, :n], F[b : b + 1, :n])

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        if len(self.opts) == 1:
            return self.opts[0]._best_x, self.opts[0]._best_f
        xs = np.concatenate([o._best_x for o in self.opts])
        return xs, np.concatenate([o._best_f for o in self.opts])


# --- the loop -------------------------------------------------------------------------
def _run(
    driver: _Native | _Lockstep, batch: BatchProblem, budget: int, *, single: bool
) -> BatchResult:
    B = batch.size
    remaining = np.full(B, budget, dtype=np.int64)
    told: list[np.ndarray] = []  # per round: how many points each problem was told
    bests: list[np.ndarray] = []  # per round: every problem's best energy after the tell
    pad = np.clip(batch.initial[:, :1, :], batch.lower[:, None], batch.upper[:, None])
    while True:
        stopped = driver.stopped()  # a bool (all problems together) or one per problem
        active = remaining > 0 if stopped is False else (remaining > 0) & ~np.asarray(stopped)
        if not np.count_nonzero(active):  # (faster than .any() on a tiny array)
            break
        X, counts = driver.ask(active, remaining)
        k = short = int(counts[0])
        if B > 1:
            k, short = int(counts.max()), int(counts.min())
        if X.shape[1] != k:
            X = X[:, :k]
        padding = None
        if short < k:  # problems that asked fewer points, or none: fill with a valid point
            padding = np.arange(k)[None, :] >= counts[:, None]
            X = np.where(padding[..., None], pad, X)
        F = _evaluate(batch, X, padding, driver.label, single)
        driver.tell(X, F, counts, k)
        remaining -= counts
        told.append(counts)  # a fresh array each round
        bests.append(driver.best()[1].copy())
    best_x, best_f = driver.best()
    return BatchResult(
        x=best_x.copy(),
        f=best_f.copy(),
        evaluations=budget - remaining,
        told=np.array(told).reshape(-1, B) > 0,
        bests=np.array(bests).reshape(-1, B),
        optimizer=driver.label,
    )


def _evaluate(
    batch: BatchProblem, X: np.ndarray, padding: np.ndarray | None, label: str, single: bool
) -> np.ndarray:
    """``batch.energy(X)`` checked: shape ``(B, P)``, finite wherever a point is real."""
    F = as_energies(batch.energy(X), batch.energy)
    if F.shape != X.shape[:2]:
        expected = f"({X.shape[1]},)" if single else str(X.shape[:2])
        got = F.shape[1:] if single and F.ndim == 2 and F.shape[0] == 1 else F.shape
        raise ValueError(
            f"energy {callable_name(batch.energy)} returned shape {got} for points of shape "
            f"{X.shape[1:] if single else X.shape}; expected {expected}, one energy per point"
        )
    if all_finite(F):
        return F
    bad = ~np.isfinite(F) if padding is None else ~np.isfinite(F) & ~padding
    if bad.any():
        b, i = first_bad(bad)
        problem = "" if single else f" of problem {b}"
        x = np.array2string(X[b, i], precision=4, threshold=20)
        raise ValueError(
            f"energy {callable_name(batch.energy)} returned {F[b, i]} for point {i}{problem} "
            f"asked by optimizer {label!r} (x = {x}); energies must be finite"
        )
    return F
