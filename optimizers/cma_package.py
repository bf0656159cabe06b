"""CMA-ES through the ``cma`` package's ask/tell: the reference that the batched ``cma`` is held to.

Registered as ``cma-ref``. :mod:`handsearch.optimizers.cma_es` (registered as ``cma``)
is the one to use: natively batched, it solves the HSO pipeline's hundreds of problems
per layer as arrays, where this class runs one ``cma.CMAEvolutionStrategy`` per problem
(``minimize_batch`` clones it). The two are the same method with different details —
``cma`` adds active (negative-weight) covariance updates by default, its own bound
handling (``BoundTransform``) and its own sep-CMA rates — so they are compared
statistically (median final energy over seeds, ``tests/test_cma.py``), not step by step.

The search distribution starts at the mean of the M proposal samples with
per-dimension standard deviations ``sigma * std(samples)`` (``CMA_stds``); where the
samples do not spread (M = 1, or a constant coordinate) the problem's ``scale`` is
used instead. The initial samples themselves are not evaluated. Bounds go to
``cma``'s own bound handling; the budget is managed by our loop, and the search also
ends when one of ``cma``'s termination criteria fires (``stopped``).

Randomness: ``cma`` draws its normal samples through its ``randn`` option, which is
set to the Generator passed in, so CMA-ES obeys the project's seeding rule (same seed,
same result) without touching NumPy's global state. A last generation cut short by
the budget is scored but not told to ``cma`` (it would distort the update, and there is
no next generation anyway). Not batched: ``minimize_batch`` runs one clone per problem.
Options (``popsize``, ``sigma``, ``diagonal``) are those of the batched ``cma``.
"""

from __future__ import annotations

import warnings

import numpy as np

from handsearch.optimizers._validation import check_positive, check_positive_int
from handsearch.optimizers.protocol import Optimizer, Problem
from handsearch.optimizers.registry import register

__all__ = ["CMAPackage"]


@register("cma-ref")
class CMAPackage(Optimizer):
    """CMA-ES through the cma package, one problem at a time: the reference for the batched cma."""

    def __init__(
        self, popsize: int | None = None, sigma: float = 1.0, diagonal: bool = False
    ) -> None:
        owner = type(self).__name__
        self.popsize = None if popsize is None else check_positive_int(popsize, "popsize", owner)
        self.sigma = check_positive(sigma, "sigma", owner)
        if not isinstance(diagonal, bool):
            raise ValueError(f"{owner}: option diagonal must be True or False, got {diagonal!r}")
        self.diagonal = diagonal

    def _setup(self, problem: Problem, rng: np.random.Generator, budget: int | None) -> None:
        import cma  # imported here: it pulls in scipy.stats (seconds), only for those who use it

        samples = problem.initial
        spread = samples.std(axis=0) if len(samples) > 1 else np.zeros(problem.dim)
        spread = np.where(spread > 0, spread, problem.scale)
        x0 = np.clip(samples.mean(axis=0), problem.lower, problem.upper)
        options = {
            "CMA_stds": spread,
            "CMA_diagonal": self.diagonal,
            "randn": lambda *shape: rng.standard_normal(shape),
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
        }
        if self.popsize is not None:
            options["popsize"] = self.popsize
        if problem.bounded:
            options["bounds"] = [
                [None if np.isinf(v) else float(v) for v in problem.lower],
                [None if np.isinf(v) else float(v) for v in problem.upper],
            ]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cma warns about initial sigma vs bounds etc.
            self.es_ = cma.CMAEvolutionStrategy(x0, self.sigma, options)
        self._pending: list[np.ndarray] = []
        self._cut = False

    def _ask(self) -> np.ndarray:
        self._pending = self.es_.ask()
        return np.array(self._pending)

    def _tell(self, X: np.ndarray, f: np.ndarray) -> None:
        if len(X) < len(self._pending):
            self._cut = True
            return
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.es_.tell(self._pending, f.tolist())

    def _is_stopped(self) -> bool:
        return self._cut or bool(getattr(self, "es_", None) is not None and self.es_.stop())
