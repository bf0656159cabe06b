"""Gaussian local random search around the incumbent: the baseline every optimizer should beat.

The first ask scores the first ``popsize`` proposal samples (all M if fewer). Every
later ask draws ``popsize`` points ``x_best + sigma_b * scale * N(0, I)`` around each
problem's incumbent. After a round that did not improve a problem's incumbent its
step ``sigma_b`` is multiplied by ``shrink``, so the search narrows in on the
incumbent; ``shrink = 1`` is plain fixed-step random search (registered as
``random-fixed``). Natively batched: one ``(B, popsize, d)`` draw per round.
"""

from __future__ import annotations

import numpy as np

from handsearch.optimizers._validation import check_fraction, check_positive, check_positive_int
from handsearch.optimizers.protocol import BatchProblem, Optimizer
from handsearch.optimizers.registry import register

__all__ = ["RandomSearch"]


@register("random-fixed", shrink=1.0, description="Gaussian random search with a fixed step")
@register("random")
class RandomSearch(Optimizer):
    """Gaussian local random search around the incumbent, step shrinking when it fails."""

    batched = True

    def __init__(self, popsize: int = 10, sigma: float = 1.0, shrink: float = 0.85) -> None:
        owner = type(self).__name__
        self.popsize = check_positive_int(popsize, "popsize", owner)
        self.sigma = check_positive(sigma, "sigma", owner)
        self.shrink = check_fraction(shrink, "shrink", owner)

    def initial_needed(self, budget: int) -> int:
        """The first population: ``min(popsize, budget)`` samples."""
        return min(self.popsize, budget)

    def _setup_batch(
        self, batch: BatchProblem, rng: np.random.Generator, budget: int | None
    ) -> None:
        self.sigma_ = np.full(batch.size, self.sigma)
        self._first = True

    def _ask_batch(self) -> np.ndarray:
        batch = self.batch_
        if self._first:
            return batch.initial[:, : self.popsize]
        incumbent, self._before = self._best_x, self._best_f.copy()
        noise = self.rng_.standard_normal((batch.size, self.popsize, batch.dim))
        steps = (self.sigma_[:, None] * batch.scale)[:, None, :]
        return incumbent[:, None, :] + steps * noise

    def _tell_batch(self, X: np.ndarray, F: np.ndarray) -> None:
        if self._first:
            self._first = False
            return
        improved = self._best_f < self._before  # the base class keeps the best
        self.sigma_ = np.where(improved, self.sigma_, self.sigma_ * self.shrink)
